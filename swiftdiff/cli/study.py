"""The study service's commands: create, worker, launch, status, best, export, dashboard, demo."""

import argparse
import json
import shlex
import socket
import tempfile
from dataclasses import asdict, replace
from pathlib import Path
from typing import TYPE_CHECKING

from swiftdiff.cli.common import (
    NON_NEGATIVE,
    POSITIVE,
    add_artifacts,
    add_device,
    add_home,
    add_quiet,
    add_storage,
    check_output_file,
    default_home,
    device_from,
    print_notices,
    session_from,
    whole_number,
)
from swiftdiff.device import resolve_device
from swiftdiff.errors import SwiftDiffError
from swiftdiff.locations import STORAGE_ENV
from swiftdiff.records import TrialTerms
from swiftdiff.study.spec import CASES, PARAMETERS, load_spec

if TYPE_CHECKING:
    from swiftdiff.study.latency import LatencyRow
    from swiftdiff.study.report import StudyReport
    from swiftdiff.study.studies import OpenStudy

DEFAULT_SPEC = Path("studies/demo.yaml")
CHECKPOINT_SUFFIXES = (".pt", ".pth")


def _study(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--study", required=True, help="the study's name")
    add_storage(parser)


def register(subparsers: argparse._SubParsersAction) -> None:
    create = subparsers.add_parser("create", help="create a study (and the cached teacher it needs)")
    create.add_argument(
        "--case", choices=CASES,
        help="objective: eq. 10 (mse), eq. 11-14 (balance), both Ratio_err and inference time (pareto), or "
        "Ratio_err under the spec's latency budget (realtime); default: the spec's",
    )  # fmt: skip
    create.add_argument("--spec", type=Path, default=DEFAULT_SPEC, help=f"study spec (default: {DEFAULT_SPEC})")
    create.add_argument("--study", help="study name (default: the spec's name, suffixed by the case if it differs)")
    create.add_argument("--resume", action="store_true", help="reopen the study if it exists")
    create.add_argument("--no-build", action="store_true", help="do not build the teacher; fail if it is not cached")
    create.add_argument(
        "--weak-validation", action="store_true",
        help="create the study even where the teacher is not 10 %% better than holding the last pose on validation",
    )  # fmt: skip
    create.add_argument("--data", type=Path, help="dataset folder replacing the spec's data (one `data import` wrote)")
    add_storage(create)
    for add in (add_artifacts, add_home, add_device, add_quiet):
        add(create)
    create.set_defaults(action=run_create)

    worker = subparsers.add_parser("worker", help="run trials of a study until its budget is reached")
    _study(worker)
    worker.add_argument("--threads", type=POSITIVE, help="CPU threads for this worker")
    for add in (add_artifacts, add_home, add_device):
        add(worker)
    worker.set_defaults(action=run_worker_command)

    launch_parser = subparsers.add_parser("launch", help="start N workers on this host and follow the study")
    _study(launch_parser)
    launch_parser.add_argument("-n", type=POSITIVE, help="number of workers (default: the spec's parallel)")
    launch_parser.add_argument(
        "--devices", help="comma-separated devices, assigned round-robin (default: cuda:0 or cpu)"
    )
    for add in (add_artifacts, add_home, add_quiet):
        add(launch_parser)
    launch_parser.set_defaults(action=run_launch)

    stat = subparsers.add_parser("status", help="trial counts by state, the best so far, running trials")
    _study(stat)
    stat.add_argument("--json", action="store_true", help="print the status as JSON")
    stat.set_defaults(action=run_status)

    best = subparsers.add_parser("best", help="the best trial's parameters and terms (pareto: the whole front)")
    _study(best)
    best.add_argument("--format", choices=("table", "json"), default="table", help="output (default: table)")
    best.set_defaults(action=run_best)

    export = subparsers.add_parser(
        "export", help="write the best (or a chosen) trial's model as a checkpoint, or as ONNX (--out X.onnx)"
    )
    source = export.add_mutually_exclusive_group(required=True)
    source.add_argument("--study", help="the study whose trial to export")
    source.add_argument("--checkpoint", type=Path, help="a checkpoint to export as ONNX instead of a study's trial")
    export.add_argument("--trial", type=NON_NEGATIVE, help="trial number (default: the best)")
    export.add_argument("--out", type=Path, required=True, help="a checkpoint file, or an .onnx graph")
    export.add_argument("--joints", type=POSITIVE, help="ONNX: the joint layout (default: H36M's 32, AMASS's 22)")
    add_storage(export)
    add_artifacts(export)
    add_home(export)
    export.set_defaults(action=run_export)

    dash = subparsers.add_parser("dashboard", help="optuna-dashboard on the project's storage and artifact store")
    add_storage(dash)
    dash.add_argument("--host", default="127.0.0.1", help="address to bind (default: 127.0.0.1, this machine only)")
    dash.add_argument("--port", type=whole_number(1, 65535), default=8080, help="port to listen on (default: 8080)")
    add_artifacts(dash)
    add_home(dash)
    dash.set_defaults(action=run_dashboard)

    rep = subparsers.add_parser(
        "report", help="the paper's table and figures: the one-step teacher vs each study's best (pareto: its front)"
    )
    add_storage(rep)
    rep.add_argument("--study", action="extend", nargs="+",
                     help="studies to include (default: every swiftdiff study there)")
    rep.add_argument("--samples", type=POSITIVE, default=50, help="K predictions per observation (default: 50)")
    rep.add_argument("--out-dir", type=Path, help="where report.csv and report.md go (default: HOME/reports)")
    for add in (add_artifacts, add_home, add_device, add_quiet):
        add(rep)
    rep.set_defaults(action=run_report)

    demo = subparsers.add_parser(
        "demo", help="everything on the synthetic dataset: teacher, a balance study, best, report"
    )
    add_storage(demo)
    demo.add_argument("--spec", type=Path, default=DEFAULT_SPEC, help=f"study spec (default: {DEFAULT_SPEC})")
    for add in (add_home, add_quiet):
        add(demo)
    demo.set_defaults(action=run_demo)


def _default_devices() -> list[str]:
    import torch

    return ["cuda:0"] if torch.cuda.is_available() else ["cpu"]


def run_create(args: argparse.Namespace) -> int:
    from swiftdiff.study.studies import create_study

    spec = load_spec(args.spec)
    if args.data is not None:  # absolute, so that workers started from any folder find it
        spec = replace(spec, data=str(args.data.resolve()))
    case = args.case or spec.case
    name = args.study or (spec.name if case == spec.case else f"{spec.name}-{case}")
    session = session_from(args)
    _, existed = create_study(
        spec, case=case, session=session, name=name, resume=args.resume, home=args.home,
        device=device_from(args), build=not args.no_build, progress=not args.quiet, on_data=print_notices,
        weak_validation=args.weak_validation, artifacts=args.artifacts,
    )  # fmt: skip
    print(f"{'reopened' if existed else 'created'} study '{name}' ({case}) in {session.masked}")
    launch_command = f"swiftdiff-study launch --study {name} -n {spec.budget.parallel}"
    if args.home != default_home():
        launch_command += f" --home {shlex.quote(str(args.home))}"
    if not args.storage:
        print(f"next: {launch_command}")
    elif session.parsed.password is None:
        print(f"next: {launch_command} --storage {shlex.quote(args.storage)}")
    else:  # a password is never printed: the command reads the URL from the environment
        print(f"next: export {STORAGE_ENV}='<the URL you gave, password included>'; {launch_command}")
    return 0


def run_worker_command(args: argparse.Namespace) -> int:
    from swiftdiff.study.worker import run_worker

    ran = run_worker(
        args.study, session_from(args), home=args.home, device=device_from(args), threads=args.threads,
        artifacts=args.artifacts,
    )  # fmt: skip
    print(f"worker done: {ran} trial(s) run here; the study's budget is reached")
    return 0


def run_launch(args: argparse.Namespace) -> int:
    from swiftdiff.study.launch import launch
    from swiftdiff.study.reading import run_summary
    from swiftdiff.study.studies import open_study

    opened = open_study(args.study, session_from(args))
    devices = args.devices.split(",") if args.devices else _default_devices()
    for device in devices:
        resolve_device(device)
    n = opened.spec.budget.parallel if args.n is None else args.n
    code = launch(opened, n=n, devices=devices, home=args.home, progress=not args.quiet, artifacts=args.artifacts)
    if code == 0:
        print("\n".join(run_summary(opened.study, opened.spec.trials)))
    return code


def run_status(args: argparse.Namespace) -> int:
    from swiftdiff.study.reading import format_values, status, versus_preset_line
    from swiftdiff.study.studies import open_study

    opened = open_study(args.study, session_from(args))
    report = status(opened.study, opened.spec.trials)
    if args.json:
        print(json.dumps(asdict(report), indent=2, default=str))
        return 0
    counts = ", ".join(f"{state.lower()} {count}" for state, count in report.counts.items() if count)
    diverged = f"; diverged {report.diverged}, told the search the worst value" if report.diverged else ""
    noisy = f"; timing noisy in trial(s) {', '.join(map(str, report.timing_noisy))}" if report.timing_noisy else ""
    print(f"study {report.study}: {report.finished} of {report.budget} finished "
          f"({counts or 'no trials'}{diverged}{noisy})")  # fmt: skip
    if report.no_feasible:
        print(f"so far {report.no_feasible}")
    if report.best:
        best = report.best
        print(f"best so far: trial {best.number}, value {best.value:.6g}, {best.params}")
        if report.versus_preset:
            print(f"  {versus_preset_line(report.versus_preset)}")
    if report.front:
        print(f"Pareto front so far: {len(report.front)} trial(s)")
        for trial in report.front:
            print(f"  trial {trial.number}: {format_values(trial.values)}, {trial.params}")
    for trial in report.running:
        print(f"running: trial {trial.number} on {trial.worker} ({trial.device}) for {trial.age_s} s")
    _print_latency_table(report.latency_table)
    return 0


def _print_latency_table(rows: list["LatencyRow"]) -> None:
    """The study's latency table, one line per architecture, host and device (tables.align would
    import torch, which `status` never needs)."""
    if not rows:
        return
    print("latency table (each architecture timed once per host and device; every trial of it uses that timing):")
    for row in rows:
        noisy = " (noisy)" if row.noisy else ""
        latency = "" if row.latency_ms is None else f", latency {row.latency_ms:.3g} ms"
        drift = "" if row.largest_drift is None else f", largest drift {row.largest_drift:.1%}"
        print(f"  {row.architecture:<9} on {row.host} ({row.device}): Time_s {row.student_ms:.3g} ms, "
              f"Time_t {row.teacher_ms:.3g} ms, Ratio_inf {row.ratio_inf:.3f}{noisy}{latency}; "
              f"used by {row.uses} trial(s), re-timed {row.retimings} time(s){drift}")  # fmt: skip


def run_best(args: argparse.Namespace) -> int:
    from swiftdiff.study.studies import open_study

    return _print_best(open_study(args.study, session_from(args)), args.format)


def _print_best(opened: "OpenStudy", output: str) -> int:
    from swiftdiff.records import MEANINGS
    from swiftdiff.study.reading import best_trial, is_multi_objective, trial_summary, versus_preset_line

    study, record = opened.study, opened.record
    if is_multi_objective(study):
        return _print_front(study, record.case, output)
    summary = trial_summary(study, best_trial(study))
    if output == "json":
        print(json.dumps(asdict(summary) | {"case": record.case}, indent=2))
        return 0
    print(f"best trial {summary.number} of '{study.study_name}' ({record.case}): {summary.value:.6g}")
    for name, value in {**summary.params, **summary.terms}.items():
        shown = f"{value:.6g}" if isinstance(value, float) else str(value)
        print(f"  {name:<17} {shown:<11} {MEANINGS.get(name, '')}".rstrip())
    if summary.timing_note:
        print(f"note: {summary.timing_note}")
    if summary.versus_preset:
        print(versus_preset_line(summary.versus_preset))
    return 0


FRONT_COLUMNS = (*PARAMETERS, *TrialTerms.FRONT)


def _print_front(study, case: str, output: str) -> int:
    from swiftdiff.study.reading import pareto_front, trial_summary
    from swiftdiff.tables import align

    front = [trial_summary(study, trial) for trial in pareto_front(study)]
    if output == "json":
        print(json.dumps({"case": case, "front": [asdict(trial) for trial in front]}, indent=2))
        return 0
    print(f"Pareto front of '{study.study_name}' ({case}): {len(front)} trial(s), none better on both objectives")
    header = ["trial", *front[0].values, *FRONT_COLUMNS]
    rows = []
    for trial in front:
        details = {**trial.params, **trial.terms}
        cells = [*trial.values.values(), *(details.get(column, "-") for column in FRONT_COLUMNS)]
        rows.append([str(trial.number), *(f"{v:.4g}" if isinstance(v, float) else str(v) for v in cells)])
    print(align(header, rows))
    print(f"pick one: swiftdiff-study export --study {study.study_name} --trial N --out FILE")
    return 0


def run_export(args: argparse.Namespace) -> int:
    from swiftdiff.checkpoint import load_checkpoint
    from swiftdiff.export.graph import ONNX_OPSET, export_onnx
    from swiftdiff.study.artifacts import study_artifacts
    from swiftdiff.study.reading import chosen_trial, export_trial, format_values, objective_values
    from swiftdiff.study.studies import open_study

    onnx = args.out.suffix == ".onnx"
    check_output_file(args.out)
    if not onnx and args.out.suffix not in CHECKPOINT_SUFFIXES:
        raise SwiftDiffError(f"--out {args.out}: write a checkpoint as .pt or a graph as .onnx")
    if args.checkpoint is not None:
        if not onnx:
            raise SwiftDiffError(f"--checkpoint is exported as ONNX: give an --out ending in .onnx, not {args.out}")
        out = export_onnx(load_checkpoint(args.checkpoint), args.out, joints=args.joints)
        print(f"wrote {out}: ONNX opset {ONNX_OPSET} of {args.checkpoint}")
        return 0
    opened = open_study(args.study, session_from(args))
    study, store = opened.study, study_artifacts(opened.record, args.home, args.artifacts)
    trial = chosen_trial(study, args.trial)
    what = f"trial {trial.number} ({format_values(objective_values(study, trial))}, {trial.params})"
    if not onnx:
        out = export_trial(study, trial, store, args.out)
        print(f"wrote {out}: {what}")
        return 0
    with tempfile.TemporaryDirectory() as folder:
        checkpoint = load_checkpoint(export_trial(study, trial, store, Path(folder) / "trial.pt"))
    out = export_onnx(checkpoint, args.out, joints=args.joints)
    print(f"wrote {out}: ONNX opset {ONNX_OPSET} of {what}")
    return 0


def run_report(args: argparse.Namespace) -> int:
    from swiftdiff.study.report import write_report

    out_dir = args.out_dir or args.home / "reports"
    report = write_report(
        session_from(args), args.study, home=args.home, out_dir=out_dir, device=device_from(args),
        samples=args.samples, progress=not args.quiet, artifacts=args.artifacts,
    )  # fmt: skip
    _print_report(report)
    return 0


def _print_report(report: "StudyReport") -> None:
    from swiftdiff.tables import format_text, legend

    for note in report.notes:
        print(f"note: {note}")
    print(format_text(report.results))
    print("\n".join(legend(report.results)))
    csv_path, md_path = report.tables
    names = ", ".join(path.name for path in report.figures)
    print(f"wrote {csv_path} and {md_path}, with {len(report.figures)} figures ({names})")


def run_demo(args: argparse.Namespace) -> int:
    """The embedded default, re-runnable: a finished demo study is reopened and only reported."""
    from swiftdiff.study.launch import launch
    from swiftdiff.study.report import write_report
    from swiftdiff.study.studies import create_study, open_study

    spec = load_spec(args.spec)
    session = session_from(args)
    device = resolve_device("cpu")
    create_study(
        spec, case=spec.case, session=session, name=spec.name, resume=True, home=args.home,
        device=device, progress=not args.quiet,
    )  # fmt: skip
    print(f"study '{spec.name}' ({spec.case}): {spec.trials} trials, {spec.budget.parallel} workers, "
          f"in {session.masked}")  # fmt: skip
    opened = open_study(spec.name, session)
    launch(opened, n=spec.budget.parallel, devices=["cpu"], home=args.home, progress=not args.quiet)
    _print_best(opened, "table")
    report = write_report(
        session, [spec.name], home=args.home, out_dir=args.home / "reports" / "demo", device=device,
        progress=not args.quiet,
    )  # fmt: skip
    _print_report(report)
    return 0


def run_dashboard(args: argparse.Namespace) -> int:
    import optuna_dashboard

    from swiftdiff.study.artifacts import dashboard_artifacts

    check_port_free(args.host, args.port)
    session = session_from(args)
    store = dashboard_artifacts(session.study_records(), session.masked, args.home, args.artifacts)
    print(f"optuna-dashboard on http://{args.host}:{args.port}/ (storage {session.masked}, artifacts {store.url})")
    try:
        optuna_dashboard.run_server(session.storage, host=args.host, port=args.port, artifact_store=store)
    except OSError as error:  # taken in the moment since the check
        raise SwiftDiffError(port_taken(args.host, args.port, error)) from None
    return 0


def check_port_free(host: str, port: int) -> None:
    """A one-line error where the dashboard could not listen on host:port (the server would end
    in a traceback after saying it listens)."""
    try:
        socket.create_server((host, port)).close()  # with SO_REUSEADDR, as the server binds
    except OSError as error:
        raise SwiftDiffError(port_taken(host, port, error)) from None


def port_taken(host: str, port: int, error: OSError) -> str:
    reason = (error.strerror or str(error)).split(" (while attempting")[0]
    return f"the dashboard cannot listen on {host}:{port}: {reason}; give another with --port (or --host)"
