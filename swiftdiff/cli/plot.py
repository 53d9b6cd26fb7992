"""`plot progress` (the paper's Fig. 3) and `plot predictions` (Fig. 4), as PNG and SVG, the
predictions optionally as a GIF too (drawn by swiftdiff/study/report.py, which `report` uses too)."""

import argparse
from pathlib import Path

from swiftdiff.cli.common import (
    NON_NEGATIVE,
    POSITIVE,
    add_artifacts,
    add_device,
    add_home,
    add_quiet,
    add_storage,
    device_from,
    session_from,
)
from swiftdiff.errors import SwiftDiffError


def register(subparsers: argparse._SubParsersAction) -> None:
    plot = subparsers.add_parser("plot", help="figures: search progress, predicted motion")
    kinds = plot.add_subparsers(title="figures", metavar="FIGURE", required=True)

    progress = kinds.add_parser("progress", help="objective per trial and best so far (pareto: the front), per study")
    progress.add_argument("--study", action="extend", nargs="+",
                          help="studies to draw (default: every swiftdiff study there)")
    _common(progress)
    progress.set_defaults(action=run_progress)

    predictions = kinds.add_parser(
        "predictions", help="stick figures of sampled futures: the teacher, the one-step model, the chosen SwiftDiff"
    )
    predictions.add_argument("--study", required=True, help="the study whose trial is drawn")
    predictions.add_argument("--trial", type=NON_NEGATIVE,
                             help="trial number (default: the best; pareto studies need one)")
    predictions.add_argument("--window", type=NON_NEGATIVE, help="test window index (default: the most multimodal one)")
    predictions.add_argument("--samples", type=POSITIVE, default=3, help="futures drawn per model (default: 3)")
    predictions.add_argument("--seed", type=NON_NEGATIVE, default=0, help="noise seed, the same for every model")
    predictions.add_argument("--gif", action="store_true", help="also write an animated GIF")
    predictions.add_argument(
        "--view", type=float, metavar="DEG",
        help="a fixed camera angle about the vertical axis (default: facing the person in the last observed frame)",
    )  # fmt: skip
    _common(predictions)
    for add in (add_artifacts, add_device, add_quiet):
        add(predictions)
    predictions.set_defaults(action=run_predictions)


def _common(parser: argparse.ArgumentParser) -> None:
    add_storage(parser)
    parser.add_argument("--out-dir", type=Path, help="where the figures go (default: HOME/figures)")
    add_home(parser)


def run_progress(args: argparse.Namespace) -> int:
    from swiftdiff.study.report import draw_progress, swiftdiff_studies

    session = session_from(args)
    studies = swiftdiff_studies(session, args.study)
    if not studies:
        raise SwiftDiffError(f"no swiftdiff study in {session.masked}")
    for path in draw_progress(studies, args.out_dir or args.home / "figures"):
        print(f"wrote {path}")
    return 0


def run_predictions(args: argparse.Namespace) -> int:
    from swiftdiff.study.reading import chosen_trial
    from swiftdiff.study.report import draw_predictions
    from swiftdiff.study.studies import open_study

    opened = open_study(args.study, session_from(args))
    trial = chosen_trial(opened.study, args.trial)
    paths = draw_predictions(
        opened, trial, args.home, args.out_dir or args.home / "figures", device=device_from(args),
        window=args.window, samples=args.samples, seed=args.seed, gif=args.gif, progress=not args.quiet,
        view_deg=args.view, artifacts=args.artifacts,
    )  # fmt: skip
    for path in paths:
        print(f"wrote {path}")
    return 0

