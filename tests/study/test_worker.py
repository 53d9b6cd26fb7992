import re
import statistics
import time
from types import SimpleNamespace

import optuna
import pytest
import torch
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState, create_trial

from swiftdiff.study import callbacks
from swiftdiff.study.launch import worker_plan
from swiftdiff.study.storage import StorageSession
from swiftdiff.study.worker import Objective, next_step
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


def test_a_trial_cut_off_before_its_first_heartbeat_is_failed_and_run_again(tmp_path, capsys):
    """The database went away between a trial's start and its first heartbeat: Optuna's stale check
    never fails such a trial, so the worker that ran it does, once the database is back."""
    session = StorageSession(f"sqlite:///{tmp_path / 'db.sqlite'}")
    session.enable_heartbeat(interval=1, grace_period=1, max_retry=2)
    study = optuna.create_study(storage=session.storage, study_name="cut")
    study.enqueue_trial({"x": 0.3})
    with pytest.warns(UserWarning, match="Heartbeat"):  # a trial asked outside optimize, as a cut-off one looks
        study.ask({"x": FloatDistribution(0, 1)})  # RUNNING, and no heartbeat ever recorded
    time.sleep(1.5)  # past the grace period
    with pytest.warns(optuna.exceptions.ExperimentalWarning):
        optuna.storages.fail_stale_trials(study)
    assert [t.state for t in study.trials] == [TrialState.RUNNING]  # passed over: it would hold its slot for ever
    worker = SimpleNamespace(session=session, study=study)
    Objective.fail_cut_off(worker)
    cut, retry = study.trials
    assert cut.state == TrialState.FAIL and retry.state == TrialState.WAITING and retry.params == {"x": 0.3}
    assert retry.system_attrs["failed_trial"] == 0
    assert "trial 0: cut off by the outage; failed here" in capsys.readouterr().out
    Objective.fail_cut_off(worker)  # the retry it enqueued is not a trial it started: left for whoever claims it
    assert [t.state for t in study.trials] == [TrialState.FAIL, TrialState.WAITING] and not capsys.readouterr().out


class DatabaseGoneInAsk(optuna.samplers.RandomSampler):
    """The database going away inside `study.ask`, after the trial is written RUNNING and before
    `optimize` starts its heartbeat and objective (Optuna reads the trial back, then calls this)."""

    def before_trial(self, study, trial):
        raise optuna.exceptions.StorageInternalError("server closed the connection unexpectedly")


@pytest.mark.parametrize("enqueued", [True, False], ids=["claimed-from-waiting", "created"])
def test_a_trial_cut_off_inside_ask_before_its_objective_runs_is_failed_and_run_again(enqueued, tmp_path, capsys):
    """Both ways `study.ask` starts a trial: claiming an enqueued one, and creating one (Optuna's
    cached storage creates it through the RDB storage's private `_create_new_trial`)."""
    session = StorageSession(f"sqlite:///{tmp_path / 'db.sqlite'}")
    session.enable_heartbeat(interval=1, grace_period=1, max_retry=2)
    created = optuna.create_study(storage=session.storage, study_name="cut")
    if enqueued:
        created.enqueue_trial({"x": 0.3})
    study = optuna.load_study(study_name="cut", storage=session.storage, sampler=DatabaseGoneInAsk())
    ran = []
    with pytest.raises(optuna.exceptions.StorageInternalError):
        study.optimize(lambda trial: ran.append(trial) or 1.0, n_trials=1)
    assert not ran and [t.state for t in study.trials] == [TrialState.RUNNING]  # no objective, no heartbeat
    Objective.fail_cut_off(SimpleNamespace(session=session, study=study))
    cut, retry = study.trials
    assert cut.state == TrialState.FAIL and retry.state == TrialState.WAITING
    assert retry.system_attrs.get("fixed_params") == ({"x": 0.3} if enqueued else None)  # never suggested
    assert "trial 0: cut off by the outage; failed here" in capsys.readouterr().out


def test_worker_plan_round_robin_and_thread_split():
    assert worker_plan(3, ["cuda:0", "cuda:1"], cores=16) == [("cuda:0", 1), ("cuda:1", 1), ("cuda:0", 1)]
    assert worker_plan(2, ["cpu"], cores=2) == [("cpu", 1), ("cpu", 1)]
    assert worker_plan(4, ["cpu"], cores=16) == [("cpu", 4)] * 4
    assert worker_plan(3, ["cpu"], cores=2) == [("cpu", 1)] * 3


class WeightIsTheEstimate:
    def estimate(self, model, **_):
        return model.weight.item()


@pytest.mark.parametrize(("decay", "reported"), [(None, 3.0), (0.5, 2.25)])
def test_the_pruner_judges_the_weights_moving_average_where_the_spec_asks(decay, reported):
    # a one-weight student, 1, 2 and 3 after the epoch's three steps: the weights themselves report
    # 3; their moving average at decay 0.5 starts at 1, goes halfway to 2, then halfway to 3: 2.25
    study = optuna.create_study(pruner=optuna.pruners.NopPruner())
    model = torch.nn.Linear(1, 1, bias=False)
    run = SimpleNamespace(model=model, state=SimpleNamespace(epoch=0, epoch_loss=0.0),
                          settings=SimpleNamespace(epochs=2))  # fmt: skip
    spec = SimpleNamespace(case="mse", weights=None, objectives=("mse",))
    report = callbacks.ReportObjective(study.ask(), WeightIsTheEstimate(), spec, None, 1, None, average_decay=decay)
    report.on_train_start(run)
    for weight in (1.0, 2.0, 3.0):
        with torch.no_grad():
            model.weight.fill_(weight)
        report.on_step(run)
    run.state.epoch = 1
    report.on_epoch_end(run)
    assert study.trials[0].intermediate_values == {1: reported} and model.weight.item() == 3.0


def test_the_last_trial_running_on_a_host_takes_the_idle_cores(monkeypatch, capsys):
    monkeypatch.setattr(callbacks, "all_cores", lambda: 4)
    study = optuna.create_study()
    mine, beside, elsewhere = study.ask(), study.ask(), study.ask()
    for trial, where in ((mine, "h:1"), (beside, "h:2"), (elsewhere, "other-host:1")):
        trial.set_user_attr("worker", where)
    run = SimpleNamespace(state=SimpleNamespace(epoch=3))
    share = callbacks.ShareIdleCores(study, mine, "h", share=2)
    before = torch.get_num_threads()
    try:
        share.on_train_start(run)
        share.on_epoch_end(run)
        assert torch.get_num_threads() == 2  # another trial trains on this host
        study.tell(beside, 1.0)
        share.on_epoch_end(run)  # a trial on another host does not count
        assert torch.get_num_threads() == 4
        assert "trial 0: 4 thread(s) from epoch 4 (the last trial running on this host)" in capsys.readouterr().out
        beside_again = study.ask()
        beside_again.set_user_attr("worker", "h:2")
        share.on_epoch_end(run)
        assert torch.get_num_threads() == 2
        share.on_epoch_end(run)  # and says nothing while nothing changes
        assert capsys.readouterr().out.count("thread(s)") == 1
    finally:
        torch.set_num_threads(before)


def test_trials_of_one_architecture_take_its_timing_from_the_latency_table(micro_spec, home, tmp_path, capsys):
    """Two trials of the same 1 x 16 student (different learning rates): the second is scored with
    the first's timing, untimed; a trial of another shape is timed itself. `status` shows the table."""
    url = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    spec = micro_spec(budget={"trials": 3, "parallel": 1}, sampler={"type": "RandomSampler", "seed": 0})
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    study = load(url)
    for lr, layers in ((1e-3, 1), (2e-3, 1), (1e-3, 2)):
        study.enqueue_trial({"lr": lr, "num_layers": layers, "latent_dim": 16})
    code, _, error = cli(capsys, "worker", "--study", "svc", *common)
    study = load(url)
    assert code == 0 and [trial.state for trial in study.trials] == [TrialState.COMPLETE] * 3, error
    first, second, other = (trial.user_attrs for trial in study.trials)
    assert first["latency_timed_here"] and not second["latency_timed_here"] and other["latency_timed_here"]
    assert first["latency_entry"] == second["latency_entry"] != other["latency_entry"]
    for name in ("ratio_inf", "inference_time", "teacher_inference_time", "timing_ratios"):
        assert second[name] == first[name], name
    assert first["ratio_inf"] == pytest.approx(statistics.median(first["timing_ratios"]) - 1)
    entries = {key: value for key, value in study.user_attrs.items() if key.startswith("latency:")}
    assert sorted(entries) == sorted([first["latency_entry"], other["latency_entry"]])
    assert entries[first["latency_entry"]]["uses"] == 2 and entries[other["latency_entry"]]["uses"] == 1
    code, out, _ = cli(capsys, "status", "--study", "svc", "--storage", url)
    assert code == 0 and "latency table" in out
    assert len([line for line in out.splitlines() if line.lstrip().startswith(("1 x 16", "2 x 16"))]) == 2, out


def test_a_pruned_trial_keeps_its_intermediate_values_and_no_checkpoint(micro_spec, home, tmp_path, capsys):
    """A pruner that stops every trial at its first report (above any balance): the trial ends
    PRUNED at that epoch, with the estimate it was judged by, and stores no student."""
    url = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    spec = micro_spec(
        budget={"trials": 1, "parallel": 1}, training={"epochs": 4, "batch_size": 16, "windows_per_epoch": 32},
        pruner={"type": "ThresholdPruner", "upper": -100.0},
    )  # fmt: skip
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    code, out, error = cli(capsys, "worker", "--study", "svc", *common)
    (trial,) = load(url).trials
    assert code == 0 and trial.state == TrialState.PRUNED, error
    assert list(trial.intermediate_values) == [1] and trial.user_attrs["pruned_at_epoch"] == 1
    assert trial.value == trial.intermediate_values[1]
    assert "artifact_id" not in trial.user_attrs and "ratio_err" not in trial.user_attrs
    # a log line a reader can place in time: the clock, the time so far and what is left
    assert re.search(r"^\d\d:\d\d:\d\d trial 0: epoch 1 of 4 \(\d+ s, about \d+ s left\), loss \S+, "
                     r"estimated balance \S+; pruned$", out, re.MULTILINE), out  # fmt: skip


def test_a_full_length_trial_reports_at_every_tenth_and_a_successive_halving_pruner_judges_it(
    micro_spec, home, tmp_path, capsys
):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    common = ["--storage", url, "--home", str(home)]
    spec = micro_spec(
        budget={"trials": 1, "parallel": 1}, training={"epochs": 10, "batch_size": 16, "windows_per_epoch": 32},
        pruner={"type": "SuccessiveHalvingPruner", "min_resource": 2, "reduction_factor": 3, "moving_average": 0.9},
    )  # fmt: skip
    assert cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)[0] == 0
    assert cli(capsys, "worker", "--study", "svc", *common)[0] == 0
    (trial,) = load(url).trials
    assert trial.state == TrialState.COMPLETE and sorted(trial.intermediate_values) == list(range(1, 11))
    assert trial.user_attrs["epochs_run"] == 10 and "artifact_id" in trial.user_attrs
    rungs = {key: value for key, value in trial.system_attrs.items() if key.startswith("completed_rung_")}
    assert rungs == {"completed_rung_0": trial.intermediate_values[2], "completed_rung_1": trial.intermediate_values[6]}
