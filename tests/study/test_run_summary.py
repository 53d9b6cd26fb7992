"""What launch says at the end of a run and while it runs, on a study built by hand."""

import datetime

import optuna
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState, create_trial

from swiftdiff.study.launch import time_left
from swiftdiff.study.reading import run_summary

START = datetime.datetime(2026, 12, 16, 12, 0, 0)


def _trial(state: TrialState, seconds: float, value: float | None = None, **attrs) -> optuna.trial.FrozenTrial:
    trial = create_trial(
        state=state, value=value, params={"lr": 0.01}, distributions={"lr": FloatDistribution(1e-3, 0.1, log=True)},
        user_attrs=attrs,
    )  # fmt: skip
    trial.datetime_start, trial.datetime_complete = START, START + datetime.timedelta(seconds=seconds)
    return trial


def _study() -> optuna.Study:
    study = optuna.create_study(study_name="svc")
    study.add_trial(_trial(TrialState.COMPLETE, 60, 2.5, ratio_err=0.12, ratio_acc=0.04, ratio_inf=-0.24))
    study.add_trial(_trial(TrialState.COMPLETE, 90, 2.1, ratio_err=0.10, ratio_acc=0.05, ratio_inf=-0.25))
    study.add_trial(_trial(TrialState.FAIL, 30, failure="CUDA out of memory"))
    diverged = "training diverged at epoch 6: loss 900 against 0.61"
    study.add_trial(_trial(TrialState.COMPLETE, 40, 9.9, diverged=diverged))
    return study


def test_the_end_of_a_run_says_what_happened_and_what_next():
    lines = run_summary(_study(), budget=8)
    assert lines[0] == "study svc: 3 complete (1 of them diverged), 1 failed, 0 pruned of a budget of 8"
    assert lines[1] == "  the last failure: training diverged at epoch 6: loss 900 against 0.61"
    assert lines[2] == "best: trial 1, value 2.1, {'lr': 0.01} (ratio_err 0.1, ratio_acc 0.05, ratio_inf -0.25)"
    assert lines[3] == "next:" and "export --study svc --out best.pt" in lines[5] and "dashboard" in lines[-1]


def test_the_time_left_comes_from_the_trials_own_durations():
    trials = _study().get_trials()
    # the finished (complete) trials took 60, 90 and 40 s, 63.3 s on average (a failed one does not
    # count towards the budget); 5 trials left on 2 workers: 3 rounds, 190 s
    assert time_left(trials, budget=8, workers=2) == "3 min"
    assert time_left(trials, budget=5, workers=2) == "63 s"
    assert time_left(trials, budget=3, workers=2) == "0 s"
    assert time_left([], budget=3, workers=2) == "?"
