"""`swiftdiff-study evaluate` and `swiftdiff-study distill`: the paper's table for any checkpoints,
and one stage-2 run against a cached teacher."""

import argparse
import json
import sys
from pathlib import Path

from swiftdiff.checkpoint import load_checkpoint, save_checkpoint
from swiftdiff.cli.common import add_data, add_device, add_home, add_precision, add_quiet, device_from
from swiftdiff.data import load_dataset, preset_data
from swiftdiff.distill import distill_student
from swiftdiff.errors import SwiftDiffError
from swiftdiff.prediction import Predictor, constant_velocity_metrics, last_pose_metrics
from swiftdiff.presets import PRESETS, get_preset
from swiftdiff.report import format_text, model_row, write_tables
from swiftdiff.scoring import StudentScorer
from swiftdiff.study.spec import check_positive
from swiftdiff.teacher_cache import open_teacher

ROLE_NAMES = {"teacher": "Teacher", "one-step": "One-step TransFusion", "student": "SwiftDiff"}


def register(subparsers: argparse._SubParsersAction) -> None:
    ev = subparsers.add_parser("evaluate", help="the paper's table (time, APD, ADE/FDE/MMADE/MMFDE) for checkpoints")
    ev.add_argument("--checkpoint", type=Path, action="append", required=True,
                    help="a teacher, one-step or SwiftDiff checkpoint; repeat to compare several")  # fmt: skip
    ev.add_argument("--steps", type=int, help="DDIM steps for teacher checkpoints (default: the teacher's own)")
    ev.add_argument("--samples", type=int, default=50, help="K predictions per observation (default: 50)")
    ev.add_argument("--seed", type=int, default=0, help="noise seed of the sampled futures (default: 0)")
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

    distill = subparsers.add_parser("distill", help="stage 2: train one SwiftDiff MLP against a cached teacher")
    distill.add_argument("--teacher", required=True, help="key of the cached one-step teacher (see `teacher show`)")
    distill.add_argument("--preset", choices=sorted(PRESETS), default="tiny", help="stage-2 defaults (default: tiny)")
    distill.add_argument("--layers", type=int, help="number of mixer blocks (default: the preset's)")
    distill.add_argument("--dim", type=int, help="latent dimension (default: the preset's)")
    distill.add_argument("--lr", type=float, help="peak learning rate (default: the preset's)")
    distill.add_argument("--epochs", type=int, help="epochs (default: the preset's)")
    distill.add_argument("--grad-clip", type=float, help="largest gradient norm a step takes (default: the preset's)")
    distill.add_argument("--seed", type=int, default=0, help="seed of the initial weights and the noise (default: 0)")
    distill.add_argument("--out", type=Path, required=True, help="student checkpoint file to write")
    add_precision(distill, "how the trained student is timed and its Acc measured")
    for add in (add_data, add_home, add_device, add_quiet):
        add(distill)
    distill.set_defaults(action=run_distill)


def _data_for(checkpoint_path: Path, dataset: str, data_arg: Path | None):
    if data_arg is not None:
        return load_dataset(dataset, data_arg)
    sources = load_checkpoint(checkpoint_path).meta.get("data_sources")
    if not sources:
        raise SwiftDiffError(f"{checkpoint_path}: the checkpoint does not record its data; pass --data")
    source = Path(sources[0])
    return load_dataset(dataset, source if dataset == "h36m" else source.parent)


def run_evaluate(args: argparse.Namespace) -> int:
    if args.samples < 1:
        raise SwiftDiffError(f"--samples must be at least 1, got {args.samples}")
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
    csv_path, md_path = write_tables(results, args.out_dir or args.home / "reports")
    print(f"wrote {csv_path} and {md_path}")
    return 0


def run_distill(args: argparse.Namespace) -> int:
    for option in ("layers", "dim", "lr", "epochs", "grad_clip"):
        check_positive(f"--{option.replace('_', '-')}", getattr(args, option))
    preset = get_preset(args.preset)
    teacher = open_teacher(args.home, args.teacher)
    data = preset_data(preset, args.data)
    settings = preset.stage2.with_overrides(lr=args.lr, epochs=args.epochs, grad_clip=args.grad_clip)
    device = device_from(args)
    scorer = StudentScorer(teacher, device, timing_samples=preset.eval_samples, precision=args.precision)
    result = distill_student(
        teacher, data, settings, num_layers=preset.student["num_layers"] if args.layers is None else args.layers,
        latent_dim=preset.student["latent_dim"] if args.dim is None else args.dim, dropout=preset.student["dropout"],
        device=device, seed=args.seed, progress=not args.quiet, scorer=scorer,
    )  # fmt: skip
    save_checkpoint(args.out, result.checkpoint)
    terms = result.terms
    shown = {name: round(value, 6) if isinstance(value, float) else value for name, value in terms.as_dict().items()}
    shown["timing_pairs"] = len(shown.pop("timing_ratios"))  # each ratio is in the checkpoint's terms
    print(json.dumps(shown, indent=2))
    if terms.timing_noisy:
        print(f"warning: the timing stayed noisy (paired ratios spread {terms.timing_spread:.2f}); Ratio_inf "
              f"{terms.ratio_inf:.4g} is their median: time again on a quiet host", file=sys.stderr)  # fmt: skip
    still = scorer.last_pose_terms()
    if result.terms.ratio_acc >= still["ratio_acc"]:
        print(f"warning: the student's best-of-K ADE on validation ({result.terms.ade_b:.4f} m) is not below "
              "holding the last pose's: it predicts worse than standing still", file=sys.stderr)  # fmt: skip
    print(f"wrote {args.out}")
    return 0
