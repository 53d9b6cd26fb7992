"""Real worker processes against real databases: six at once on SQLite and on PostgreSQL, a worker
killed with SIGKILL in the middle of a trial, SIGTERM to launch and launching again, and a worker
started elsewhere continuing the same study."""

import os
import signal
import subprocess
import time
from collections import Counter
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from tests.servers import wait_for
from tests.study.conftest import SLOW_TRAINING, cli, load, swiftdiff_process
from tests.study.own_postgresql import OwnPostgreSQL

pytestmark = pytest.mark.slow  # launches workers

COMPLETE, RUNNING, WAITING, FAIL = TrialState.COMPLETE, TrialState.RUNNING, TrialState.WAITING, TrialState.FAIL


def create(capsys, spec, common) -> None:
    code, _, error = cli(capsys, "create", "--spec", str(spec), "--no-build", "--quiet", *common)
    assert code == 0, error


def pid_of(trial: optuna.trial.FrozenTrial) -> int | None:
    worker = trial.user_attrs.get("worker")
    return int(worker.rsplit(":", 1)[1]) if worker else None


def trial_states(study: optuna.Study) -> str:
    return ", ".join(f"{trial.number} {trial.state.name}" for trial in study.trials)


def log_tails(folder: Path, *more: Path, lines: int = 25) -> str:
    """The last lines of every worker's log in `folder`, and of `more`."""
    return "\n".join(f"--- {path.name}\n" + "\n".join(path.read_text().splitlines()[-lines:])
                     for path in [*sorted(folder.glob("worker-*.log")), *more] if path.is_file())  # fmt: skip


def assert_artifacts_kept(study: optuna.Study, home) -> None:
    for trial in study.get_trials(states=(COMPLETE,)):
        stored = optuna.artifacts.get_all_artifact_meta(trial, storage=study._storage)
        (checkpoint,) = [artifact for artifact in stored if artifact.filename.endswith(".pt")]
        assert checkpoint.artifact_id == trial.user_attrs["artifact_id"], trial.number
        assert all((home / "artifacts" / artifact.artifact_id).is_file() for artifact in stored), trial.number


@pytest.mark.parametrize(
    ("storage_url", "workers", "trials"), [("sqlite", 4, 16), ("postgresql", 6, 24)], indirect=["storage_url"]
)
def test_many_workers_reach_the_budget_exactly(storage_url, workers, trials, micro_spec, home, capsys):
    common = ["--storage", storage_url, "--home", str(home)]
    spec = micro_spec(budget={"trials": trials, "parallel": workers}, sampler={"n_startup_trials": 10, "seed": 0})
    create(capsys, spec, common)
    code, _, error = cli(capsys, "launch", "--study", "svc", "-n", str(workers), "--quiet", *common)
    assert code == 0, error
    study = load(storage_url)
    states = Counter(trial.state for trial in study.trials)
    assert states[COMPLETE] == trials and states[RUNNING] == states[WAITING] == 0, states
    assert [trial.number for trial in study.trials] == list(range(len(study.trials)))
    assert all("surplus" in trial.user_attrs for trial in study.get_trials(states=(FAIL,)))  # only the budget guard
    assert len({pid_of(trial) for trial in study.get_trials(states=(COMPLETE,))}) > 1
    logs = "".join(path.read_text() for path in (home / "logs" / "svc").glob("worker-*.log"))
    for trouble in ("database is locked", "Deadlock", "deadlock", "Traceback"):
        assert trouble not in logs
    assert logs.count("worker done") == workers
    assert_artifacts_kept(study, home)


@pytest.mark.parametrize("storage_url", ["postgresql"], indirect=True)
def test_a_worker_killed_mid_trial_is_retried(storage_url, micro_spec, home, capsys, tmp_path):
    spec = micro_spec(
        training=SLOW_TRAINING, budget={"trials": 6, "parallel": 3},
        heartbeat={"interval": 1, "grace_period": 3, "max_retry": 2},
    )  # fmt: skip
    common = ["--storage", storage_url, "--home", str(home)]
    create(capsys, spec, common)
    workers = [
        swiftdiff_process("worker", "--study", "svc", "--threads", "1", *common, log=tmp_path / f"worker-{index}.log")
        for index in range(3)
    ]
    victim = workers[0]
    study = load(storage_url)

    def victims_trial():
        running = study.get_trials(deepcopy=False, states=(RUNNING,))
        return next((trial for trial in running if pid_of(trial) == victim.pid), None)

    orphan = wait_for(victims_trial, 90, "a trial of the first worker")
    time.sleep(0.3)  # into its training
    victim.kill()
    victim.wait()
    for worker in workers[1:]:
        assert worker.wait(timeout=120) == 0
    study = load(storage_url)
    assert study.trials[orphan.number].state == FAIL  # by the heartbeat: nobody else could fail it
    (retry,) = [trial for trial in study.trials if trial.system_attrs.get("failed_trial") == orphan.number]
    assert retry.state == COMPLETE and retry.params == study.trials[orphan.number].params
    assert len(study.get_trials(states=(COMPLETE,))) == 6 and not study.get_trials(states=(RUNNING, WAITING))
    assert_artifacts_kept(study, home)


@pytest.mark.parametrize("storage_url", ["sqlite"], indirect=True)
def test_sigterm_stops_launch_and_launch_resumes(storage_url, micro_spec, home, capsys, tmp_path):
    common = ["--storage", storage_url, "--home", str(home)]
    create(capsys, micro_spec(training=SLOW_TRAINING, budget={"trials": 6, "parallel": 2}), common)
    launcher = swiftdiff_process("launch", "--study", "svc", "-n", "2", "--quiet", *common, log=tmp_path / "launch.log")
    study = load(storage_url)

    def under_way():
        trials = study.get_trials(deepcopy=False)
        return any(t.state == COMPLETE for t in trials) and any(t.state == RUNNING for t in trials)

    wait_for(under_way, 90, "a finished and a running trial")
    launcher.send_signal(signal.SIGTERM)
    assert launcher.wait(timeout=90) == 130
    study = load(storage_url)
    assert not study.get_trials(states=(RUNNING, WAITING))
    for pid in {pid_of(trial) for trial in study.trials} - {None}:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)  # every worker has exited
    done = {trial.number: trial.value for trial in study.get_trials(states=(COMPLETE,))}
    assert 0 < len(done) < 6

    code, _, error = cli(capsys, "launch", "--study", "svc", "-n", "2", "--quiet", *common)
    assert code == 0, error
    study = load(storage_url)
    assert len(study.get_trials(states=(COMPLETE,))) == 6
    assert {number: study.trials[number].value for number in done} == done  # nothing completed was lost
    assert_artifacts_kept(study, home)


@pytest.mark.parametrize("storage_url", ["postgresql"], indirect=True)
def test_a_worker_elsewhere_continues_the_study(storage_url, micro_spec, home, capsys, tmp_path):
    common = ["--storage", storage_url, "--home", str(home)]
    create(capsys, micro_spec(training=SLOW_TRAINING, budget={"trials": 4, "parallel": 1}), common)
    first = swiftdiff_process(
        "worker", "--study", "svc", "--device", "cpu", "--threads", "1", *common, log=tmp_path / "first.log"
    )
    study = load(storage_url)
    wait_for(lambda: study.get_trials(deepcopy=False, states=(COMPLETE,)), 90, "a finished trial")
    first.send_signal(signal.SIGTERM)
    assert first.wait(timeout=60) == 130
    assert not load(storage_url).get_trials(states=(RUNNING,))

    second = swiftdiff_process(
        "worker", "--study", "svc", "--device", "auto", "--threads", "1", *common, log=tmp_path / "second.log"
    )
    assert second.wait(timeout=120) == 0
    study = load(storage_url)
    complete = study.get_trials(states=(COMPLETE,))
    assert len(complete) == 4 and {pid_of(trial) for trial in complete} == {first.pid, second.pid}
    assert_artifacts_kept(study, home)


@pytest.fixture
def own_postgresql():
    server = OwnPostgreSQL()
    server.start()
    try:
        yield server
    finally:
        server.remove()


def test_the_database_restarting_mid_study_loses_nothing(own_postgresql, micro_spec, home, capsys, tmp_path):
    """The study's own PostgreSQL stops for 15 s while three workers run trials, then starts again.
    Every worker waits for it and goes on, `launch` finishes the study, the budget is exact and
    nothing is lost, duplicated or left RUNNING; the trials cut off are failed and run again."""
    url = own_postgresql.url
    common = ["--storage", url, "--home", str(home)]
    spec = micro_spec(training=SLOW_TRAINING, budget={"trials": 12, "parallel": 3},
                      heartbeat={"interval": 1, "grace_period": 4, "max_retry": 3})  # fmt: skip
    create(capsys, spec, common)
    launcher = swiftdiff_process("launch", "--study", "svc", "-n", "3", "--quiet", *common, log=tmp_path / "launch.log")
    study = load(url)

    def under_way():
        trials = study.get_trials(deepcopy=False)
        return sum(t.state == COMPLETE for t in trials) >= 2 and any(t.state == RUNNING for t in trials)

    wait_for(under_way, 120, "two finished trials and a running one")
    own_postgresql.stop()
    time.sleep(15)
    own_postgresql.start()
    try:
        code = launcher.wait(timeout=300)
    except subprocess.TimeoutExpired:  # say what each worker was doing when it stopped moving
        launcher.kill()
        pytest.fail(f"launch still running 300 s after the restart; {trial_states(load(url))}\n"
                    + log_tails(home / "logs" / "svc", tmp_path / "launch.log"))  # fmt: skip
    assert code == 0, (tmp_path / "launch.log").read_text()[-2000:]  # they waited
    study = load(url)
    states = Counter(trial.state for trial in study.trials)
    assert states[COMPLETE] == 12 and states[RUNNING] == states[WAITING] == 0, states
    assert [trial.number for trial in study.trials] == list(range(len(study.trials)))
    retried = [trial.system_attrs.get("failed_trial") for trial in study.trials]
    assert len([number for number in retried if number is not None]) == len(set(retried) - {None})  # once each
    for trial in study.get_trials(states=(FAIL,)):  # each failure says why: the outage, or the budget guard
        assert trial.user_attrs.get("surplus") or trial.number in retried or "failure" in trial.user_attrs, trial
    assert_artifacts_kept(study, home)
    logs = "".join(path.read_text() for path in (home / "logs" / "svc").glob("worker-*.log"))
    assert "Traceback" not in logs and "Exception in thread" not in logs, logs[-3000:]
    assert logs.count("the database went away") == logs.count("the database is back") >= 1, logs
    assert "Traceback" not in (tmp_path / "launch.log").read_text()
