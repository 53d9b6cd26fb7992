"""`swiftdiff-study distill`: one stage-2 run against a cached teacher, as a trial runs it."""

import argparse
import json
import sys
from pathlib import Path

from swiftdiff.cli.common import (
    NON_NEGATIVE,
    POSITIVE,
    add_data,
    add_device,
    add_home,
    add_precision,
    add_quiet,
    check_output_file,
    device_from,
)
from swiftdiff.errors import SwiftDiffError
from swiftdiff.presets import PRESETS, TimingSettings, get_preset
from swiftdiff.study.spec import check_positive


def register(subparsers: argparse._SubParsersAction) -> None:
    distill = subparsers.add_parser("distill", help="stage 2: train one SwiftDiff MLP against a cached teacher")
    distill.add_argument("--teacher", required=True, help="key of the cached one-step teacher (see `teacher show`)")
    distill.add_argument("--preset", choices=sorted(PRESETS), default="tiny", help="stage-2 defaults (default: tiny)")
    distill.add_argument("--layers", type=POSITIVE, help="number of mixer blocks (default: the preset's)")
    distill.add_argument("--dim", type=POSITIVE, help="latent dimension (default: the preset's)")
    distill.add_argument("--lr", type=float, help="peak learning rate (default: the preset's)")
    distill.add_argument("--epochs", type=POSITIVE, help="epochs (default: the preset's)")
    distill.add_argument("--grad-clip", type=float, help="largest gradient norm a step takes (default: the preset's)")
    distill.add_argument("--dropout", type=float, help="the student's dropout (default: the preset's)")
    distill.add_argument("--seed", type=NON_NEGATIVE, default=0,
                         help="seed of the initial weights and the noise (default: 0)")
    distill.add_argument("--out", type=Path, required=True, help="student checkpoint file to write")
    add_precision(distill, "how the trained student is timed and its Acc measured")
    for add in (add_data, add_home, add_device, add_quiet):
        add(distill)
    distill.set_defaults(action=run_distill)


def run_distill(args: argparse.Namespace) -> int:
    from swiftdiff.checkpoint import save_checkpoint
    from swiftdiff.data import preset_data
    from swiftdiff.distill import distill_student, student_run
    from swiftdiff.scoring import StudentScorer
    from swiftdiff.teachers.entry import open_teacher

    for option in ("lr", "grad_clip"):
        check_positive(f"--{option.replace('_', '-')}", getattr(args, option))
    if args.dropout is not None and not 0 <= args.dropout < 1:
        raise SwiftDiffError(f"--dropout is a probability in [0, 1), got {args.dropout}")
    check_output_file(args.out)
    preset = get_preset(args.preset)
    teacher = open_teacher(args.home, args.teacher)
    data = preset_data(preset, args.data, home=args.home)
    run = student_run(preset, num_layers=args.layers, latent_dim=args.dim, dropout=args.dropout, lr=args.lr,
                      epochs=args.epochs, grad_clip=args.grad_clip)  # fmt: skip
    device = device_from(args)
    scorer = StudentScorer(teacher, device, timing=TimingSettings(precision=args.precision))  # a study's default timing
    result = distill_student(teacher, data, run, device=device, seed=args.seed, progress=not args.quiet, scorer=scorer)
    save_checkpoint(args.out, result.checkpoint)
    terms = result.terms
    shown = {name: round(value, 6) if isinstance(value, float) else value for name, value in terms.as_dict().items()
             if not isinstance(value, list)}  # fmt: skip
    shown["timing_pairs"] = len(terms.timing_ratios)  # each ratio is in the checkpoint's terms
    print(json.dumps(shown, indent=2))
    if terms.timing_noisy:
        print(f"warning: the timing stayed noisy (paired ratios spread {terms.timing_spread:.2f}); Ratio_inf "
              f"{terms.ratio_inf:.4g} is their median: time again on a quiet host", file=sys.stderr)  # fmt: skip
    still = scorer.last_pose_terms()
    if result.terms.ratio_acc >= still.ratio_acc:
        print(f"warning: the student's best-of-K ADE on validation ({result.terms.ade_b:.4f} m) is not below "
              "holding the last pose's: it predicts worse than standing still", file=sys.stderr)  # fmt: skip
    print(f"wrote {args.out}")
    return 0
