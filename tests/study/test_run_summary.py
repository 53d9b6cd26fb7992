"""What launch says at the end of a run and while it runs, on a study built by hand."""

import datetime
import warnings

import optuna
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState, create_trial

from swiftdiff.records import Origin, TrialTerms, attributes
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


def terms(ratio_err=0.1, ratio_acc=0.0, ratio_inf=-0.5, **given) -> dict:
    """A trained trial's terms as the worker records them (those a test gives; the rest made up)."""
    measured = TrialTerms(**{
        "mse": 1.0, "ratio_err": ratio_err, "ade_b": 0.5, "teacher_ade_b": 0.5, "ratio_acc": ratio_acc,
        "inference_time": 0.01, "inference_time_mean": 0.01, "teacher_inference_time": 0.02,
        "teacher_inference_time_mean": 0.02, "ratio_inf": ratio_inf, "ratio_inf_mean": ratio_inf, "timing_spread": 0.0,
        "timing_noisy": False, "timing_ratios": (1 + ratio_inf,), "params": 10, "epochs_run": 80, "final_loss": 0.1,
        **given,
    })  # fmt: skip
    return attributes(terms=measured)


def _study() -> optuna.Study:
    study = optuna.create_study(study_name="svc")
    study.add_trial(_trial(TrialState.COMPLETE, 60, 2.5, **terms(0.12, 0.04, -0.24)))
    study.add_trial(_trial(TrialState.COMPLETE, 90, 2.1, **terms(0.10, 0.05, -0.25)))
    study.add_trial(_trial(TrialState.FAIL, 30, failure="CUDA out of memory"))
    diverged = "training diverged at epoch 6: loss 900 against 0.61"
    study.add_trial(_trial(TrialState.COMPLETE, 40, 9.9, diverged=diverged))
    return study


def test_the_end_of_a_run_says_what_happened_and_what_next():
    lines = run_summary(_study(), budget=8)
    assert lines[0] == "study svc: 3 complete (1 of them diverged), 1 failed, 0 pruned of a budget of 8"
    assert lines[1] == "  the last failure: training diverged at epoch 6: loss 900 against 0.61"
    assert lines[2] == "best: trial 1, value 2.1, {'lr': 0.01} (Ratio_err 0.1, Ratio_acc 0.05, Ratio_inf -0.25)"
    assert lines[3] == "next:" and "export --study svc --out best.pt" in lines[5] and "dashboard" in lines[-1]


def test_the_time_left_comes_from_the_trials_own_durations():
    trials = _study().get_trials()
    # the finished (complete) trials took 60, 90 and 40 s, 63.3 s on average (a failed one does not
    # count towards the budget); 5 trials left on 2 workers: 3 rounds, 190 s
    assert time_left(trials, budget=8, workers=2) == "3 min"
    assert time_left(trials, budget=5, workers=2) == "63 s"
    assert time_left(trials, budget=3, workers=2) == "0 s"
    assert time_left([], budget=3, workers=2) == "?"


def _searched(preset_value: float, other_value: float, repeat: float | None = None) -> optuna.Study:
    """The preset's own student (trial 0), another trial, and a second training of the other's parameters."""
    study = optuna.create_study(study_name="svc")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        study.set_metric_names(["balance"])
    study.add_trial(_trial(TrialState.COMPLETE, 60, preset_value, **attributes(origin=Origin.PRESET),
                           **terms(ade_b=0.5650, inference_time=0.00045)))  # fmt: skip
    other = _trial(TrialState.COMPLETE, 60, other_value, **terms(ade_b=0.5612, inference_time=0.00031))
    other.params, other.distributions = {"lr": 0.02}, {"lr": FloatDistribution(1e-3, 0.1, log=True)}
    study.add_trial(other)
    if repeat is not None:
        again = _trial(TrialState.COMPLETE, 60, repeat, **terms(ade_b=0.5630, inference_time=0.00031))
        again.params, again.distributions = other.params, other.distributions
        study.add_trial(again)
    return study


def test_the_end_of_a_run_sets_the_winner_beside_the_preset_s_own_student():
    lines = run_summary(_searched(0.40, 0.30), budget=2)
    assert lines[2] == (
        "  the search gained 0.1 over the preset's own student (trial 0): balance 0.3 against 0.4, validation "
        "ADE-B 0.5612 m against 0.5650 m, Time_s 0.31 ms against 0.45 ms; the seed's spread is not measured in "
        "this study"
    )


def test_a_preset_that_stays_best_is_said_plainly_and_repeats_give_the_seed_spread():
    assert run_summary(_searched(0.30, 0.40), budget=2)[2] == (
        "  the preset's own student (trial 0) is the best: the search found nothing better (balance 0.3)"
    )
    line = run_summary(_searched(0.40, 0.30, repeat=0.34), budget=3)[2]
    # the two trainings of lr 0.02 scored 0.30 and 0.34: sample sd sqrt(2 * 0.02^2 / 1) = 0.02828
    assert line.endswith("; seed spread: sd 0.0283 over 2 trainings of trial 1's parameters"), line


def test_a_pruned_preset_is_set_beside_the_best_at_the_epoch_it_was_cut():
    """The preset's own student cut at epoch 48 (0.91 there): the winner's value at 48 and at the end."""
    study = optuna.create_study(study_name="svc")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        study.set_metric_names(["balance"])
    preset = _trial(TrialState.PRUNED, 40, None, **attributes(origin=Origin.PRESET))
    preset.intermediate_values = {8: 1.8, 48: 0.91}
    study.add_trial(preset)
    winner = _trial(TrialState.COMPLETE, 60, 0.249, **terms())
    winner.intermediate_values = {8: 1.5, 48: 0.52, 80: 0.249}
    study.add_trial(winner)
    assert run_summary(study, budget=2)[2] == (
        "  the preset's own student (trial 0) was pruned at epoch 48 with balance 0.91; the best (trial 1) had 0.52 "
        "there and finished at 0.249 (a lead at epoch 48: the preset's student was not trained to the end)"
    )
