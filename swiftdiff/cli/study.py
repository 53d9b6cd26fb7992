"""The study service's commands: create, worker, launch, status, best, export, dashboard, demo."""

import argparse
import json
import tempfile
from pathlib import Path

import torch

from swiftdiff.checkpoint import load_checkpoint
from swiftdiff.cli.common import add_device, add_home, add_quiet, device_from
from swiftdiff.cli.plot import draw_predictions, draw_progress, swiftdiff_studies
from swiftdiff.device import resolve_device
from swiftdiff.errors import SwiftDiffError
from swiftdiff.prediction import Predictor
from swiftdiff.report import align, format_text, model_row, write_tables
from swiftdiff.study.coordinator import create_study, open_study, spec_data, study_teacher
from swiftdiff.study.launch import launch
from swiftdiff.study.reading import (
    best_trial,
    chosen_trial,
    export_trial,
    format_values,
    has_completed,
    is_multi_objective,
    objective_values,
    pareto_front,
    reported_trials,
    status,
    trial_summary,
)
from swiftdiff.study.spec import CASES, load_spec, spec_from_dict
from swiftdiff.study.storage import mask, open_storage, storage_url
from swiftdiff.study.worker import artifact_store, run_worker

DEFAULT_SPEC = Path("studies/demo.yaml")


def _storage(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--storage", help="database URL (default: $SWIFTDIFF_STORAGE or sqlite:///storage/swiftdiff.db)"
    )


def _study(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--study", required=True, help="the study's name")
    _storage(parser)


def register(subparsers: argparse._SubParsersAction) -> None:
    create = subparsers.add_parser("create", help="create a study (and the cached teacher it needs)")
    create.add_argument(
        "--case", choices=CASES,
        help="objective: eq. 10 (mse), eq. 11-14 (balance), or both Ratio_err and inference time (pareto); "
        "default: the spec's",
    )  # fmt: skip
    create.add_argument("--spec", type=Path, default=DEFAULT_SPEC, help=f"study spec (default: {DEFAULT_SPEC})")
    create.add_argument("--study", help="study name (default: the spec's name, suffixed by the case if it differs)")
    create.add_argument("--resume", action="store_true", help="reopen the study if it exists")
    create.add_argument("--no-build", action="store_true", help="do not build the teacher; fail if it is not cached")
    _storage(create)
    for add in (add_home, add_device, add_quiet):
        add(create)
    create.set_defaults(action=run_create)

    worker = subparsers.add_parser("worker", help="run trials of a study until its budget is reached")
    _study(worker)
    worker.add_argument("--threads", type=int, help="CPU threads for this worker")
    for add in (add_home, add_device):
        add(worker)
    worker.set_defaults(action=run_worker_command)

    launch_parser = subparsers.add_parser("launch", help="start N workers on this host and follow the study")
    _study(launch_parser)
    launch_parser.add_argument("-n", type=int, default=None, help="number of workers (default: the spec's parallel)")
    launch_parser.add_argument(
        "--devices", help="comma-separated devices, assigned round-robin (default: cuda:0 or cpu)"
    )
    for add in (add_home, add_quiet):
        add(launch_parser)
    launch_parser.set_defaults(action=run_launch)

    stat = subparsers.add_parser("status", help="trial counts by state, the best so far, running trials")
    _study(stat)
    stat.add_argument("--json", action="store_true")
    stat.set_defaults(action=run_status)

    best = subparsers.add_parser("best", help="the best trial's parameters and terms (pareto: the whole front)")
    _study(best)
    best.add_argument("--format", choices=("table", "json"), default="table")
    best.set_defaults(action=run_best)

    export = subparsers.add_parser("export", help="write the best (or a chosen) trial's model as a checkpoint")
    _study(export)
    export.add_argument("--trial", type=int, help="trial number (default: the best)")
    export.add_argument("--out", type=Path, required=True)
    add_home(export)
    export.set_defaults(action=run_export)

    dash = subparsers.add_parser("dashboard", help="optuna-dashboard on the project's storage and artifact store")
    _storage(dash)
    dash.add_argument("--host", default="127.0.0.1", help="address to bind (default: 127.0.0.1, this machine only)")
    dash.add_argument("--port", type=int, default=8080)
    add_home(dash)
    dash.set_defaults(action=run_dashboard)

    rep = subparsers.add_parser(
        "report", help="the paper's table and figures: the one-step teacher vs each study's best (pareto: its front)"
    )
    _storage(rep)
    rep.add_argument("--study", action="append", help="studies to include (default: every swiftdiff study there)")
    rep.add_argument("--samples", type=int, default=50, help="K predictions per observation (default: 50)")
    rep.add_argument("--out-dir", type=Path, help="where report.csv and report.md go (default: HOME/reports)")
    for add in (add_home, add_device, add_quiet):
        add(rep)
    rep.set_defaults(action=run_report)

    demo = subparsers.add_parser(
        "demo", help="everything on the synthetic dataset: teacher, a balance study, best, report"
    )
    _storage(demo)
    demo.add_argument("--spec", type=Path, default=DEFAULT_SPEC, help=f"study spec (default: {DEFAULT_SPEC})")
    for add in (add_home, add_quiet):
        add(demo)
    demo.set_defaults(action=run_demo)


def _default_devices() -> list[str]:
    return ["cuda:0"] if torch.cuda.is_available() else ["cpu"]


def run_create(args: argparse.Namespace) -> int:
    spec = load_spec(args.spec)
    case = args.case or spec.case
    name = args.study or (spec.name if case == spec.case else f"{spec.name}-{case}")
    url = storage_url(args.storage)
    _, existed = create_study(
        spec, case=case, storage_url=url, name=name, resume=args.resume, home=args.home,
        device=device_from(args), build=not args.no_build, progress=not args.quiet,
    )  # fmt: skip
    print(f"{'reopened' if existed else 'created'} study '{name}' ({case}) in {mask(url)}")
    print(f"next: swiftdiff-study launch --study {name} -n {spec.budget['parallel']}"
          + (f" --storage {mask(url)}" if args.storage else ""))  # fmt: skip
    return 0


def run_worker_command(args: argparse.Namespace) -> int:
    ran = run_worker(
        args.study, storage_url(args.storage), home=args.home, device=device_from(args), threads=args.threads
    )
    print(f"worker done: {ran} trial(s) run here; the study's budget is reached")
    return 0


def run_launch(args: argparse.Namespace) -> int:
    url = storage_url(args.storage)
    _, spec, _ = open_study(args.study, url)
    devices = args.devices.split(",") if args.devices else _default_devices()
    for device in devices:
        resolve_device(device)
    n = spec.budget["parallel"] if args.n is None else args.n
    return launch(args.study, url, n=n, devices=devices, home=args.home, progress=not args.quiet)


def run_status(args: argparse.Namespace) -> int:
    study, spec, _ = open_study(args.study, storage_url(args.storage))
    report = status(study, spec.trials)
    if args.json:
        print(json.dumps(report, indent=2, default=str))
        return 0
    counts = ", ".join(f"{state.lower()} {count}" for state, count in report["counts"].items() if count)
    print(f"study {report['study']}: {report['finished']} of {report['budget']} finished ({counts or 'no trials'})")
    if report.get("best"):
        best = report["best"]
        print(f"best so far: trial {best['number']}, value {best['value']:.6g}, {best['params']}")
    if report.get("front"):
        print(f"Pareto front so far: {len(report['front'])} trial(s)")
        for trial in report["front"]:
            print(f"  trial {trial['number']}: {format_values(trial['values'])}, {trial['params']}")
    for trial in report["running"]:
        print(f"running: trial {trial['number']} on {trial['worker']} ({trial['device']}) for {trial['age_s']} s")
    return 0


def run_best(args: argparse.Namespace) -> int:
    study, _, record = open_study(args.study, storage_url(args.storage))
    if is_multi_objective(study):
        return _print_front(study, record["case"], args.format)
    summary = trial_summary(study, best_trial(study)) | {"case": record["case"]}
    if args.format == "json":
        print(json.dumps(summary, indent=2))
        return 0
    print(f"best trial {summary['number']} of '{args.study}' ({summary['case']}): {summary['value']:.6g}")
    for name, value in {**summary["params"], **summary["terms"]}.items():
        print(f"  {name:<16} {value:.6g}" if isinstance(value, float) else f"  {name:<16} {value}")
    return 0


FRONT_COLUMNS = ("lr", "num_layers", "latent_dim", "ade_b", "params")


def _print_front(study, case: str, output: str) -> int:
    front = [trial_summary(study, trial) for trial in pareto_front(study)]
    if output == "json":
        print(json.dumps({"case": case, "front": front}, indent=2))
        return 0
    print(f"Pareto front of '{study.study_name}' ({case}): {len(front)} trial(s), none better on both objectives")
    header = ["trial", *front[0]["values"], *FRONT_COLUMNS]
    rows = []
    for trial in front:
        details = {**trial["params"], **trial["terms"]}
        cells = [*trial["values"].values(), *(details.get(column, "-") for column in FRONT_COLUMNS)]
        rows.append([str(trial["number"]), *(f"{v:.4g}" if isinstance(v, float) else str(v) for v in cells)])
    print(align(header, rows))
    print(f"pick one: swiftdiff-study export --study {study.study_name} --trial N --out FILE")
    return 0


def run_export(args: argparse.Namespace) -> int:
    study, _, _ = open_study(args.study, storage_url(args.storage))
    trial = chosen_trial(study, args.trial)
    out = export_trial(study, trial, args.home, args.out)
    print(f"wrote {out}: trial {trial.number} ({format_values(objective_values(study, trial))}, {trial.params})")
    return 0


def run_report(args: argparse.Namespace) -> int:
    url = storage_url(args.storage)
    results, teacher_rows, drawn = [], {}, []
    device = device_from(args)
    out_dir = args.out_dir or args.home / "reports"
    studies = swiftdiff_studies(url, args.study)
    if not args.study:  # named studies must have a completed trial; of the rest, those that have one
        studies = [(study, record) for study, record in studies if has_completed(study)]
    for study, record in studies:
        teacher = study_teacher(record, args.home)
        spec = spec_from_dict(record["spec"])
        data = spec_data(spec)
        if teacher.key not in teacher_rows:
            predictor = teacher.predictor(device)
            teacher_rows[teacher.key] = _row(f"One-step TransFusion ({teacher.key[:8]})", predictor, data, args)
            results.append(teacher_rows[teacher.key])
        trials = reported_trials(study)
        for trial in trials:
            with tempfile.TemporaryDirectory() as folder:
                path = export_trial(study, trial, args.home, Path(folder) / "chosen.pt")
                predictor = Predictor.from_checkpoint(load_checkpoint(path), device, spec.timing["precision"])
            label = f"trial {trial.number}, " if is_multi_objective(study) else ""
            results.append(_row(f"SwiftDiff, {record['case']} ({label}{study.study_name})", predictor, data, args))
        drawn += draw_predictions(study, record, trials[0], args.home, out_dir, device=device, progress=not args.quiet)
    if not results:
        raise SwiftDiffError(f"no swiftdiff study with a completed trial in {mask(url)}")
    drawn = draw_progress(studies, out_dir) + drawn
    print(format_text(results))
    figures = [path for path in drawn if path.suffix == ".png"]
    csv_path, md_path = write_tables(results, out_dir, stem="report", figures=figures)
    print(f"wrote {csv_path} and {md_path}, with {len(figures)} figures ({', '.join(p.name for p in figures)})")
    return 0


def _row(name: str, predictor: Predictor, data, args: argparse.Namespace) -> dict:
    return model_row(name, predictor, data, samples=args.samples, progress=not args.quiet)


def run_demo(args: argparse.Namespace) -> int:
    """The embedded default, re-runnable: a finished demo study is reopened and only reported."""
    spec = load_spec(args.spec)
    url = storage_url(args.storage)
    device = resolve_device("cpu")
    create_study(
        spec, case=spec.case, storage_url=url, name=spec.name, resume=True, home=args.home,
        device=device, progress=not args.quiet,
    )  # fmt: skip
    print(f"study '{spec.name}' ({spec.case}): {spec.trials} trials, {spec.budget['parallel']} workers, in {mask(url)}")
    launch(spec.name, url, n=spec.budget["parallel"], devices=["cpu"], home=args.home, progress=not args.quiet)
    run_best(argparse.Namespace(study=spec.name, storage=url, format="table"))
    return run_report(argparse.Namespace(
        storage=url, study=[spec.name], samples=50, out_dir=args.home / "reports" / "demo", home=args.home,
        device="cpu", quiet=args.quiet,
    ))  # fmt: skip


def run_dashboard(args: argparse.Namespace) -> int:
    import optuna_dashboard

    storage = open_storage(storage_url(args.storage))
    print(f"optuna-dashboard on http://{args.host}:{args.port}/ (storage {mask(storage_url(args.storage))})")
    optuna_dashboard.run_server(storage, host=args.host, port=args.port, artifact_store=artifact_store(args.home))
    return 0
