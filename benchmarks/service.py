"""The service's own overhead: GPSampler's suggest time as a study grows (to 300 trials), the
storage round trip of one trial on SQLite and PostgreSQL (alone, and from 16 workers at once),
trial throughput with 1, 2 and 4 workers on trivially short trials, that overhead as a share of a
demo-size trial, the peak resident memory of one worker at the demo size and at the paper's H36M
size on the CPU; and two hosts that share only a PostgreSQL database and an S3 bucket (SeaweedFS on
loopback): 16 workers of host B on micro trials, with their trials per second, each trial's
checkpoint upload and fetch beside its length, and the time until host B's first trial starts, its
teacher fetched first; the same 16 workers on one shared disk beside them.

    python -m benchmarks.service [--smoke] [--section {all,overhead,two-hosts}] [--postgresql URL]
"""

import argparse
import datetime
import json
import multiprocessing
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import asdict
from pathlib import Path
from unittest.mock import patch

import optuna
import sqlalchemy
import yaml
from optuna.distributions import FloatDistribution, IntDistribution
from optuna.trial import TrialState

from benchmarks.machine import RESULTS, append_results, describe, markdown_table
from swiftdiff.locations import DEFAULT_HOME
from swiftdiff.records import StudyRecord, read_trial
from swiftdiff.study.storage import open_storage

SPACE = {
    "lr": FloatDistribution(1e-4, 1e-2, log=True),
    "num_layers": IntDistribution(2, 6),
    "latent_dim": IntDistribution(32, 128, step=16),
}
RUNNING = 5
LOCAL_POSTGRESQL = "postgresql://postgres@127.0.0.1:5432/test"
optuna.logging.set_verbosity(optuna.logging.WARNING)


def objective_value(params: dict) -> float:
    """A smooth stand-in objective over the search space, for filling studies."""
    return (params["num_layers"] - 4) ** 2 / 4 + (params["latent_dim"] / 128 - 0.6) ** 2 + (1e3 * params["lr"] - 3) ** 2


def suggest_time(finished: int, repeats: int) -> float:
    """Median seconds of one GPSampler proposal with `finished` complete trials and 5 running."""
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(finished):
        trial = study.ask(SPACE)
        study.tell(trial, objective_value(trial.params))
    for _ in range(RUNNING):
        study.ask(SPACE)
    study.sampler = optuna.samplers.GPSampler(seed=0, n_startup_trials=1)
    timings = []
    for _ in range(repeats):
        start = time.perf_counter()
        trial = study.ask(SPACE)
        timings.append(time.perf_counter() - start)
        study.tell(trial, state=TrialState.FAIL)  # FAIL trials do not enter the GP: the next proposal sees the same
    return statistics.median(timings)


def round_trip(url: str, trials: int, study_name: str | None = None) -> float:
    """Median seconds of one trial's storage traffic: ask, three suggestions, the worker's ten user
    attributes, tell; no work between. With `study_name`, in that (shared) study."""
    storage = open_storage(url)
    sampler = optuna.samplers.RandomSampler()
    if study_name is None:
        study = optuna.create_study(storage=storage, study_name=f"rt-{uuid.uuid4().hex[:8]}", sampler=sampler)
    else:
        study = optuna.load_study(storage=storage, study_name=study_name, sampler=sampler)
    timings = []
    for _ in range(trials):
        start = time.perf_counter()
        trial = study.ask(SPACE)  # suggests the three parameters
        for index in range(10):
            trial.set_user_attr(f"term{index}", float(index))
        study.tell(trial, objective_value(trial.params))
        timings.append(time.perf_counter() - start)
    return statistics.median(timings)


def concurrent_round_trip(url: str, clients: int, trials: int) -> tuple[float, float]:
    """`round_trip` from `clients` processes at once on one study, as that many workers would
    talk to it: the median and the slowest of their medians."""
    name = f"rt-{uuid.uuid4().hex[:8]}"
    optuna.create_study(storage=open_storage(url), study_name=name)
    with multiprocessing.get_context("spawn").Pool(clients) as pool:
        medians = pool.starmap(round_trip, [(url, trials, name)] * clients)
    return statistics.median(medians), max(medians)


def postgresql_database(admin_url: str):
    """A fresh database on the server; returns its URL and a function that drops it."""
    name = f"swiftdiff_bench_{uuid.uuid4().hex[:8]}"
    engine = sqlalchemy.create_engine(admin_url, isolation_level="AUTOCOMMIT")
    with engine.connect() as connection:
        connection.execute(sqlalchemy.text(f"CREATE DATABASE {name}"))

    def drop() -> None:
        with engine.connect() as connection:
            connection.execute(sqlalchemy.text(f"DROP DATABASE {name} WITH (FORCE)"))
        engine.dispose()

    return admin_url.rsplit("/", 1)[0] + f"/{name}", drop


def swiftdiff(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    result = subprocess.run([sys.executable, "-m", "swiftdiff", *args], capture_output=True, text=True, cwd=cwd)
    if result.returncode != 0:
        start = result.stderr.rfind("swiftdiff-study: error:")
        error = result.stderr[start:].strip() if start >= 0 else result.stderr.strip()[-300:]
        raise RuntimeError(f"swiftdiff {' '.join(args[:1])} failed: {error}{worker_log_tails(error)}")
    return result


def worker_log_tails(error: str, lines: int = 12) -> str:
    """The end of each worker log a failed `launch` points at ("... failed; see FOLDER"), so a
    benchmark that fails where nobody can look at the folder afterwards (CI) still says why."""
    named = re.search(r"failed; see (\S+)", error)
    if not named or not Path(named[1]).is_dir():
        return ""
    return "".join(f"\n--- {log.name} ---\n" + "\n".join(log.read_text(errors="replace").splitlines()[-lines:])
                   for log in sorted(Path(named[1]).glob("worker-*.log")))  # fmt: skip


def micro_study(root: Path, name: str, trials: int, parallel: int, epochs: int = 1) -> Path:
    spec = {
        "name": name, "dataset": "h36m", "preset": "micro", "data": str(root / "data"), "case": "balance",
        "search_space": {"lr": {"low": 1e-4, "high": 1e-2, "log": True}, "num_layers": {"low": 1, "high": 3},
                         "latent_dim": {"low": 16, "high": 48, "step": 16}},
        "training": {"epochs": epochs, "batch_size": 16, "windows_per_epoch": 32},
        "timing": {"samples": 4, "runs": 2}, "budget": {"trials": trials, "parallel": parallel},
        "sampler": {"n_startup_trials": 4, "seed": 0},
    }  # fmt: skip
    path = root / f"{name}.yaml"
    path.write_text(json.dumps(spec))
    return path


def micro_setup(root: Path) -> Path:
    """The micro preset's data and cached teacher under `root`; returns the home holding the teacher."""
    swiftdiff("data", "synth", "--out", str(root / "data"), "--seconds", "26", "--sequences", "1")
    swiftdiff("teacher", "build", "--preset", "micro", "--data", str(root / "data"), "--home", str(root / "home"),
              "--quiet")  # fmt: skip
    return root / "home"


def throughput(root: Path, workers: int, trials: int) -> tuple[float, float]:
    """(trials per second while trials run, wall seconds of `launch` including worker start-up)."""
    url = f"sqlite:///{root / f'throughput-{workers}.db'}"
    name = f"throughput-{workers}"
    common = ["--storage", url, "--home", str(root / "home")]
    swiftdiff("create", "--spec", str(micro_study(root, name, trials, workers)), "--quiet", *common)
    start = time.perf_counter()
    swiftdiff("launch", "--study", name, "-n", str(workers), "--quiet", *common)
    wall = time.perf_counter() - start
    study = optuna.load_study(study_name=name, storage=open_storage(url))
    done = study.get_trials(states=(TrialState.COMPLETE,))
    return len(done) / trial_span(done), wall


def trial_span(trials: list) -> float:
    """Seconds from the first trial's start to the last one's end."""
    return (max(t.datetime_complete for t in trials) - min(t.datetime_start for t in trials)).total_seconds()


def median_ms(values: list[float]) -> str:
    return f"median {1e3 * statistics.median(values):.0f} ms, slowest {1e3 * max(values):.0f} ms"


def two_hosts(root: Path, admin_url: str, workers: int, trials: int, compare: bool = True) -> list[list[str]]:
    """Host A (the micro teacher's home) creates a study whose artifacts live in a bucket; host B,
    an empty home sharing nothing with A but the database and the bucket, launches `workers`
    workers. Then (`compare`) the same workers on host A's disk alone, for comparison."""
    from tests.servers import s3_server

    url, drop = postgresql_database(admin_url)
    rows = []
    hosts = [("s3://swiftdiff/two-hosts", root / "host-b"), (None, root / "home")][: 2 if compare else 1]
    try:
        with s3_server(root / "seaweedfs", "swiftdiff") as server, patch.dict(os.environ, server.environment):
            for artifacts, home in hosts:
                rows += launched_study(root, url, artifacts, home, workers, trials)
                print(*rows[-6 if artifacts else -4 :], sep="\n", flush=True)
    finally:
        drop()
    return rows


def launched_study(
    root: Path, url: str, artifacts: str | None, home: Path, workers: int, trials: int
) -> list[list[str]]:
    """A micro study created on host A (root/home), launched with `workers` workers on `home`;
    with `artifacts`, its teacher and checkpoints go through that store."""
    from swiftdiff.study.artifacts import fetch_teacher, open_artifact_store

    name = "object-store" if artifacts else "shared-disk"
    common = ["--quiet", "--storage", url]
    given = ["--artifacts", artifacts] if artifacts else []
    spec = micro_study(root, name, trials, workers)
    swiftdiff("create", "--spec", str(spec), *common, "--home", str(root / "home"), *given)
    launched, start = datetime.datetime.now(), time.perf_counter()
    swiftdiff("launch", "--study", name, "-n", str(workers), *common, "--home", str(home))
    wall = time.perf_counter() - start
    study = optuna.load_study(study_name=name, storage=open_storage(url))
    done = study.get_trials(states=(TrialState.COMPLETE,))
    unfinished = study.get_trials(states=(TrialState.RUNNING, TrialState.WAITING))
    if len(done) != trials or unfinished:  # what tests/study/test_workers_at_scale.py holds, here at 16 workers
        raise RuntimeError(f"{name}: {len(done)} of {trials} trials completed, {len(unfinished)} unfinished")
    first = (min(t.datetime_start for t in done) - launched).total_seconds()
    lengths = [(t.datetime_complete - t.datetime_start).total_seconds() for t in done]
    uploads = [read_trial(t).seconds["checkpoint"] for t in done]
    setting = f"{'object store' if artifacts else 'shared disk'}, {workers} workers"
    home_holds = "empty: the teacher fetched first" if artifacts else "holds the teacher"
    rate = f"{len(done) / trial_span(done):.2f} trials/s ({len(done)} trials, {wall:.0f} s wall)"
    rows = [
        ["trial throughput, micro trials", setting, rate],
        ["trial length", setting, median_ms(lengths)],
        ["checkpoint save + upload per trial", setting, median_ms(uploads)],
        ["launch to the first trial's start", f"{setting}, host B's home {home_holds}", f"{first:.1f} s"],
    ]  # fmt: skip
    if artifacts is None:
        return rows
    store = open_artifact_store(artifacts)
    fetches = []
    for trial in done:
        start = time.perf_counter()
        fetched = root / f"fetched-{trial.number}.pt"
        optuna.artifacts.download_artifact(
            artifact_store=store, artifact_id=read_trial(trial).artifact_id, file_path=str(fetched)
        )
        fetches.append(time.perf_counter() - start)
    size = f"{fetched.stat().st_size / 1e3:.0f} kB each"
    rows.append(["checkpoint fetch per trial (as export and report read it)", f"{setting}, {size}", median_ms(fetches)])
    key = StudyRecord.read(study.user_attrs).teacher_key
    teacher_fetches = []
    for attempt in range(3):
        start = time.perf_counter()
        entry = fetch_teacher(key, store, root / f"teacher-fetch-{attempt}")
        teacher_fetches.append(time.perf_counter() - start)
    size = f"{sum(path.stat().st_size for path in entry.iterdir()) / 1e3:.0f} kB"
    rows.append(["teacher fetch, digests checked", f"micro teacher, {size}", median_ms(teacher_fetches)])
    return rows


def peak_memory(size: str, whole_epoch: bool = True) -> float:
    """Peak resident MB of a process that loads a stage-2 worker's models and data at `size` and
    runs training steps: 'demo' = the tiny preset (bundled teacher), 'paper' = H36M sizes. The demo
    size trains a whole epoch (the heap grows over it: two steps' peak is lower) unless `whole_epoch`
    is false, as in the smoke, which only checks the script."""
    code = f"from benchmarks.service import worker_footprint; worker_footprint({size!r}, {whole_epoch!r})"
    result = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True, cwd=Path(__file__).parent.parent
    )
    return float(result.stdout.split()[-1])


def worker_footprint(size: str, whole_epoch: bool = True) -> None:
    """Prints its own peak resident MB when done."""
    import torch

    from swiftdiff.data import preset_data
    from swiftdiff.dct import N_PRE, DCTBasis
    from swiftdiff.diffusion import DiffusionSampler, MotionDiffusion
    from swiftdiff.distill import distill_student, student_run
    from swiftdiff.models import SwiftDiffDenoiser, TransFusionDenoiser
    from swiftdiff.presets import H36M, TINY, TimingSettings
    from swiftdiff.scoring import StudentScorer
    from swiftdiff.teachers.build import build_teacher
    from swiftdiff.training.stages import distillation_loss, run_training

    cpu = torch.device("cpu")
    data = preset_data(TINY, None, home=Path(DEFAULT_HOME))
    if size == "demo":
        with tempfile.TemporaryDirectory() as home:
            teacher, _ = build_teacher(TINY, data, Path(home), device=cpu, progress=False)
            steps = {} if whole_epoch else {"windows_per_epoch": 2 * TINY.stage2.batch_size}
            run = student_run(TINY, num_layers=4, latent_dim=256, epochs=1, **steps)
            scorer = StudentScorer(teacher, cpu, timing=TimingSettings(samples=50, runs=2))
            distill_student(teacher, data, run, device=cpu, progress=False, scorer=scorer)
        print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
        return
    feats = data.config.input_feats
    teacher = TransFusionDenoiser(input_feats=feats, num_frames=N_PRE, **{**asdict(H36M.teacher), "dropout": 0.0})
    student = SwiftDiffDenoiser(input_feats=feats, num_frames=N_PRE, num_layers=12, latent_dim=768)
    diffusion = MotionDiffusion(DCTBasis(data.config.t_his, data.config.t_pred))
    sampler = DiffusionSampler.one_step(diffusion, H36M.teacher_steps)
    settings = H36M.stage2.with_overrides(epochs=1, windows_per_epoch=2 * H36M.stage2.batch_size)
    run_training(student, settings, distillation_loss(teacher, sampler, student, sampler, data, settings),
                 seed=0, description="paper-size steps", progress=False)  # fmt: skip
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)


def demo_trial_seconds(root: Path) -> float:
    """Seconds of one demo-size trial, run by a worker: the demo's first (the tiny preset's own
    2 x 256 student, which the demo spec enqueues), with the demo's epochs."""
    url = f"sqlite:///{root / 'demo-trial.db'}"
    spec = yaml.safe_load(Path("studies/demo.yaml").read_text())
    spec |= {"name": "demo-trial", "budget": {"trials": 1, "parallel": 1}}
    path = root / "demo-trial.yaml"
    path.write_text(json.dumps(spec))
    common = ["--storage", url, "--home", str(root / "home")]
    swiftdiff("create", "--spec", str(path), "--quiet", *common)
    swiftdiff("worker", "--study", "demo-trial", "--threads", "2", *common)
    (trial,) = optuna.load_study(study_name="demo-trial", storage=open_storage(url)).trials
    return (trial.datetime_complete - trial.datetime_start).total_seconds()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="few trials and no paper-size step: checks the script")
    parser.add_argument("--section", choices=("all", "overhead", "two-hosts"), default="all",
                        help="the service's own overhead, the two hosts through an object store, or both")  # fmt: skip
    parser.add_argument("--postgresql", default=LOCAL_POSTGRESQL, help="server to make a scratch database on")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args(argv)
    print(describe(), flush=True)
    sections = {"overhead": overhead_rows, "two-hosts": two_host_rows}
    with tempfile.TemporaryDirectory() as folder:  # one micro teacher for both sections
        root = Path(folder)
        micro_setup(root)
        for name, rows_of in sections.items():
            if args.section not in ("all", name):
                continue
            table = markdown_table(["measure", "setting", "value"], rows_of(args, root))
            print("\n" + table)
            if not args.no_record:
                title = {"overhead": "Service overhead", "two-hosts": "Two hosts through an object store"}[name]
                append_results(title + (" (smoke)" if args.smoke else ""), table, path=args.results)
    return 0


def two_host_rows(args: argparse.Namespace, root: Path) -> list[list[str]]:
    """`root`: where micro_setup put the data and host A's home."""
    workers, trials = (2, 4) if args.smoke else (16, 64)
    return two_hosts(root, args.postgresql, workers, trials, compare=not args.smoke)


def overhead_rows(args: argparse.Namespace, root: Path) -> list[list[str]]:
    rows = []
    sizes = (10,) if args.smoke else (10, 40, 100, 200, 300)
    for finished in sizes:
        seconds = suggest_time(finished, repeats=2 if args.smoke else 5)
        rows.append(["GPSampler suggest", f"{finished} finished, {RUNNING} running", f"{seconds * 1e3:.0f} ms"])
        print(rows[-1], flush=True)

    trials = 10 if args.smoke else 50
    sqlite = round_trip(f"sqlite:///{root / 'rt.db'}", trials)
    rows.append(["storage round trip per trial", "SQLite (WAL)", f"{sqlite * 1e3:.1f} ms"])
    url, drop = postgresql_database(args.postgresql)
    try:
        rows.append(["storage round trip per trial", "PostgreSQL", f"{round_trip(url, trials) * 1e3:.1f} ms"])
        clients = 2 if args.smoke else 16
        median, slowest = concurrent_round_trip(url, clients, trials)
        rows.append(["storage round trip per trial", f"PostgreSQL, {clients} workers at once on one study",
                     f"{median * 1e3:.1f} ms (slowest worker {slowest * 1e3:.1f} ms)"])  # fmt: skip
    finally:
        drop()
    print(rows[-3:], flush=True)

    for workers in (2,) if args.smoke else (1, 2, 4):
        rate, wall = throughput(root, workers, trials=4 if args.smoke else 24)
        rows.append(["trial throughput, trivial trials", f"{workers} worker(s)",
                     f"{rate:.2f} trials/s ({wall:.0f} s wall with start-up)"])  # fmt: skip
        print(rows[-1], flush=True)
    if not args.smoke:
        overhead = suggest_time(10, repeats=5) + round_trip(f"sqlite:///{root / 'rt2.db'}", 20)
        trial = demo_trial_seconds(root)
        rows.append(["service overhead per demo-size trial", f"{trial:.1f} s trial",
                     f"{overhead * 1e3:.0f} ms ({100 * overhead / trial:.2f} %)"])  # fmt: skip
        print(rows[-1], flush=True)
    sizes = {"demo": "demo (tiny preset, 4x256 student: the demo's largest)",
             "paper": "paper H36M (9x512 teacher, 12x768 student, batch 256)"}  # fmt: skip
    for size, what in list(sizes.items())[: 1 if args.smoke else 2]:
        what += " (two training steps)" if args.smoke else ""
        rows.append(["peak resident memory of a worker", what, f"{peak_memory(size, not args.smoke):.0f} MB"])
        print(rows[-1], flush=True)

    return rows


if __name__ == "__main__":
    sys.exit(main())
