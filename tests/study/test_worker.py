import statistics

import optuna
import pytest
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState, create_trial

from swiftdiff.study.launch import worker_plan
from swiftdiff.study.worker import next_step
from tests.study.conftest import cli, load


def study_with(complete: int, running: int, waiting: int = 0) -> optuna.Study:
    study = optuna.create_study()
    for _ in range(complete):
        study.add_trial(create_trial(value=1.0, params={"x": 0.5}, distributions={"x": FloatDistribution(0, 1)}))
    for _ in range(running):
        study.ask()
    for _ in range(waiting):
        study.enqueue_trial({"x": 0.1})
    return study


def test_next_step_counts_running_trials_elsewhere():
    assert next_step(study_with(complete=6, running=0), budget=6) == "done"
    assert next_step(study_with(complete=4, running=1), budget=6) == "run"
    assert next_step(study_with(complete=5, running=1), budget=6) == "wait"  # the last slot is taken
    assert next_step(study_with(complete=5, running=1, waiting=1), budget=6) == "run"  # a retried trial
    pruned = study_with(complete=5, running=0)
    pruned.add_trial(create_trial(state=TrialState.PRUNED, params={}, distributions={}))
    assert next_step(pruned, budget=6) == "done"


def test_worker_plan_round_robin_and_thread_split():
    assert worker_plan(3, ["cuda:0", "cuda:1"], cores=16) == [("cuda:0", 1), ("cuda:1", 1), ("cuda:0", 1)]
    assert worker_plan(2, ["cpu"], cores=2) == [("cpu", 1), ("cpu", 1)]
    assert worker_plan(4, ["cpu"], cores=16) == [("cpu", 4)] * 4
    assert worker_plan(3, ["cpu"], cores=2) == [("cpu", 1)] * 3


def test_trials_of_one_architecture_pool_their_timings(micro_spec, home, tmp_path, capsys):
    """Two trials of the same 1 x 16 student (different learning rates): the second's Ratio_inf is
    the median over both trials' paired ratios; a trial of another shape pools nothing."""
    url = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    spec = micro_spec(budget={"trials": 3, "parallel": 1}, sampler={"type": "RandomSampler", "seed": 0})
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    study = load(url)
    for lr, layers in ((1e-3, 1), (2e-3, 1), (1e-3, 2)):
        study.enqueue_trial({"lr": lr, "num_layers": layers, "latent_dim": 16})
    code, _, error = cli(capsys, "worker", "--study", "svc", *common)
    trials = load(url).trials
    assert code == 0 and [trial.state for trial in trials] == [TrialState.COMPLETE] * 3, error
    first, second, other = (trial.user_attrs for trial in trials)
    assert second["timing_pooled_with"] == [0] and "timing_pooled_with" not in other
    assert second["ratio_inf"] == pytest.approx(statistics.median(first["timing_ratios"] + second["timing_ratios"]) - 1)
    assert first["ratio_inf"] == pytest.approx(statistics.median(first["timing_ratios"]) - 1)
