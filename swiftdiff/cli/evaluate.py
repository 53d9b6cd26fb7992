"""`swiftdiff-study evaluate`: the paper's table for any checkpoints."""

import argparse
from pathlib import Path

from swiftdiff.cli.common import (
    NON_NEGATIVE,
    POSITIVE,
    add_data,
    add_device,
    add_home,
    add_precision,
    add_quiet,
    device_from,
)
from swiftdiff.errors import SwiftDiffError

ROLE_NAMES = {"teacher": "Teacher", "one-step": "One-step TransFusion", "student": "SwiftDiff"}


def register(subparsers: argparse._SubParsersAction) -> None:
    ev = subparsers.add_parser("evaluate", help="the paper's table (time, APD, ADE/FDE/MMADE/MMFDE) for checkpoints")
    ev.add_argument("--checkpoint", type=Path, action="append", required=True,
                    help="a teacher, one-step or SwiftDiff checkpoint; repeat to compare several")  # fmt: skip
    ev.add_argument("--steps", type=POSITIVE, help="DDIM steps for teacher checkpoints (default: the teacher's own)")
    ev.add_argument("--samples", type=POSITIVE, default=50, help="K predictions per observation (default: 50)")
    ev.add_argument("--seed", type=NON_NEGATIVE, default=0, help="noise seed of the sampled futures (default: 0)")
    ev.add_argument(
        "--baseline", action="store_true",
        help="add the last observed pose and its constant-velocity extrapolation as rows",
    )  # fmt: skip
    ev.add_argument("--out-dir", type=Path, help="where the CSV and Markdown go (default: HOME/reports)")
    ev.add_argument("--name", action="append", help="row names, in the order of --checkpoint")
    add_precision(ev, "how SwiftDiff checkpoints run (TransFusion ones always run float32)")
    for add in (add_data, add_home, add_device, add_quiet):
        add(ev)
    ev.set_defaults(action=run_evaluate)


def _data_for(checkpoint_path: Path, dataset: str, data_arg: Path | None):
    from swiftdiff.checkpoint import load_checkpoint
    from swiftdiff.data import load_dataset

    if data_arg is not None:
        return load_dataset(dataset, data_arg)
    sources = load_checkpoint(checkpoint_path).meta.get("data_sources")
    if not sources:
        raise SwiftDiffError(f"{checkpoint_path}: the checkpoint does not record its data; pass --data")
    source = Path(sources[0])
    if not source.exists():  # recorded relative to where it was trained, or on another host
        raise SwiftDiffError(f"{checkpoint_path}: the data it was trained on ({source}) is not here; pass --data")
    return load_dataset(dataset, source if dataset == "h36m" else source.parent)


def run_evaluate(args: argparse.Namespace) -> int:
    from swiftdiff.checkpoint import load_checkpoint
    from swiftdiff.prediction import Predictor, constant_velocity_metrics, last_pose_metrics
    from swiftdiff.tables import format_text, legend, model_row, write_tables

    if args.name and len(args.name) != len(args.checkpoint):
        raise SwiftDiffError(f"{len(args.name)} --name for {len(args.checkpoint)} --checkpoint")
    device = device_from(args)
    checkpoints = [load_checkpoint(path) for path in args.checkpoint]
    datasets = {checkpoint.dataset for checkpoint in checkpoints}
    if len(datasets) != 1:
        raise SwiftDiffError(f"the checkpoints are for different datasets: {', '.join(sorted(datasets))}")
    data = _data_for(args.checkpoint[0], checkpoints[0].dataset, args.data)
    results = []
    for index, (path, checkpoint) in enumerate(zip(args.checkpoint, checkpoints, strict=True)):
        if args.steps and checkpoint.role == "teacher":
            checkpoint.teacher_steps = args.steps
        precision = args.precision if checkpoint.kind == "swiftdiff" else "float32"
        predictor = Predictor.from_checkpoint(checkpoint, device, precision)
        name = args.name[index] if args.name else f"{ROLE_NAMES[checkpoint.role]} ({path.name})"
        results.append(
            model_row(name, predictor, data, samples=args.samples, seed=args.seed, progress=not args.quiet)
        )
    if args.baseline:
        results.append({"name": "Last observed pose", "steps": 0, "params": 0, "metrics": last_pose_metrics(data)})
        results.append({"name": "Constant velocity (last two observed frames)", "steps": 0, "params": 0,
                        "metrics": constant_velocity_metrics(data)})  # fmt: skip
    print(format_text(results))
    print("\n".join(legend(results)))
    csv_path, md_path = write_tables(results, args.out_dir or args.home / "reports")
    print(f"wrote {csv_path} and {md_path}")
    return 0
