"""Starting N workers on this host: devices assigned round-robin, CPU threads split so the workers
do not oversubscribe the cores, the study's progress shown while they run, and Ctrl-C or SIGTERM
stopping every worker cleanly (each fails its running trial rather than leaving it RUNNING)."""

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import sqlalchemy
from optuna.trial import TrialState

from swiftdiff.errors import SwiftDiffError
from swiftdiff.locations import ARTIFACTS_ENV, STORAGE_ENV
from swiftdiff.progress import ProgressLines, progress_bar
from swiftdiff.study.artifacts import study_artifacts
from swiftdiff.study.inputs import study_teacher
from swiftdiff.study.reading import is_multi_objective
from swiftdiff.study.stopping import StopSignal
from swiftdiff.study.studies import OpenStudy
from swiftdiff.study.worker import FINISHED, finished_trials

STOP_GRACE_S = 60


def worker_plan(n: int, devices: list[str], cores: int) -> list[tuple[str, int]]:
    """(device, threads) of each worker: devices round-robin; the cores split evenly between
    the workers that run on the CPU, at least one thread each."""
    if n < 1:
        raise SwiftDiffError(f"-n must be at least 1, got {n}")
    assigned = [devices[i % len(devices)] for i in range(n)]
    on_cpu = sum(device == "cpu" for device in assigned) or 1
    cpu_threads = max(1, cores // on_cpu)
    return [(device, cpu_threads if device == "cpu" else 1) for device in assigned]


def worker_command(
    name: str, storage_url: str, *, device: str, threads: int, home: Path, artifacts: str | None = None
) -> tuple[list[str], dict[str, str]]:
    """A worker's command line and environment. The storage URL travels in the environment, where
    other users of the host cannot read it (a command line is visible to all in `ps`); so does an
    artifact store URL given to `launch`."""
    env = {**os.environ, STORAGE_ENV: storage_url, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    if artifacts:
        env[ARTIFACTS_ENV] = artifacts
    command = [
        sys.executable, "-m", "swiftdiff", "worker", "--study", name,
        "--device", device, "--threads", str(threads), "--home", str(home),
    ]  # fmt: skip
    return command, env


def launch(
    opened: OpenStudy, *, n: int, devices: list[str], home: Path, progress: bool = True, artifacts: str | None = None
) -> int:
    study, spec, name, storage_url = opened.study, opened.spec, opened.study.study_name, opened.session.url
    if finished_trials(study) >= spec.trials:  # nothing left to run: no worker started only to find so
        return 0
    study_teacher(opened.record, home, artifacts)  # fetched or refused here, not in every worker
    study_artifacts(opened.record, home, artifacts).check()  # and when the artifact store is not usable
    plan = worker_plan(n, devices, os.cpu_count() or 1)
    logs = home / "logs" / name
    logs.mkdir(parents=True, exist_ok=True)
    workers = []
    for index, (device, threads) in enumerate(plan):
        log = (logs / f"worker-{index}.log").open("a")
        command, env = worker_command(name, storage_url, device=device, threads=threads, home=home,
                                      artifacts=artifacts)  # fmt: skip
        workers.append((subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT), log))

    bar = progress_bar(total=spec.trials, initial=finished_trials(study), desc=name, unit="trial",
                       disable=not progress, line_each_step=True,
               bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]")  # fmt: skip
    try:
        with StopSignal() as stop:
            while any(process.poll() is None for process, _ in workers):
                stop.sleep(1.0)
                _update(bar, study, len(workers))
            _update(bar, study, len(workers))
    except KeyboardInterrupt:
        _stop(workers)
        bar.close()
        print(f"stopped {len(workers)} workers; `swiftdiff-study launch --study {name}` resumes", file=sys.stderr)
        return 130
    finally:
        for _, log in workers:
            log.close()
    bar.close()
    failed = [index for index, (process, _) in enumerate(workers) if process.returncode != 0]
    if failed:
        reasons = "".join(f"\n  worker {index}: {last_line(logs / f'worker-{index}.log')}" for index in failed)
        raise SwiftDiffError(f"worker(s) {', '.join(map(str, failed))} failed; see {logs}{reasons}")
    return 0


def last_line(log: Path) -> str:
    """The last non-blank line a worker wrote (its error, where it failed)."""
    lines = [line for line in log.read_text(errors="replace").splitlines() if line.strip()]
    return lines[-1][-300:] if lines else "(its log is empty)"


def time_left(trials: list, budget: int, workers: int) -> str:
    """The time the budget still needs, from the finished trials' own durations (the bar's own rate
    counts trials over wall time since `launch` began, which says nothing while the first run)."""
    durations = [(t.datetime_complete - t.datetime_start).total_seconds() for t in trials
                 if t.state in FINISHED and t.datetime_start and t.datetime_complete]  # fmt: skip
    left = budget - sum(t.state in FINISHED for t in trials)
    if not durations or left <= 0:
        return "?" if left > 0 else "0 s"
    seconds = sum(durations) / len(durations) * math.ceil(left / max(workers, 1))
    return f"{seconds / 60:.0f} min" if seconds >= 120 else f"{seconds:.0f} s"


def _update(bar: ProgressLines, study: optuna.Study, workers: int) -> None:
    try:
        trials = study.get_trials(deepcopy=False)
    except (sqlalchemy.exc.SQLAlchemyError, optuna.exceptions.StorageInternalError):
        return  # the database is away: the workers wait for it, and the bar waits with them
    bar.update(sum(t.state in FINISHED for t in trials) - bar.n)
    complete = [t.values for t in trials if t.state == TrialState.COMPLETE]
    running = sum(t.state == TrialState.RUNNING for t in trials)
    left = time_left(trials, bar.total, workers)
    if is_multi_objective(study):
        bar.set_postfix(front=len(study.best_trials) if complete else 0, running=running, left=left)
    else:
        bar.set_postfix(best=f"{min(complete)[0]:.4g}" if complete else "-", running=running, left=left)


def _stop(workers: list) -> None:
    for process, _ in workers:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
    deadline = time.time() + STOP_GRACE_S
    for process, _ in workers:
        try:
            process.wait(timeout=max(0.0, deadline - time.time()))
        except subprocess.TimeoutExpired:
            process.kill()
