"""`swiftdiff-study data ...`: generate the synthetic dataset, import BVH motion capture, summarise
any dataset."""

import argparse
import json
from dataclasses import asdict, replace
from pathlib import Path

from swiftdiff.cli.common import (
    NON_NEGATIVE,
    POSITIVE,
    add_mocap_options,
    add_quiet,
    add_val_fraction,
    check_output_folder,
    mocap_settings,
    named_subjects,
    print_notices,
)
from swiftdiff.data import DATASETS, DEFAULT_VAL_CLIPS, DEFAULT_VAL_FRACTION, MotionData, load_dataset

FORMATS = tuple(DATASETS)  # the synthetic dataset is written in, and BVH imported into, either layout


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("data", help="motion datasets: generate the synthetic one, inspect any")
    commands = parser.add_subparsers(title="data commands", metavar="COMMAND", required=True)

    synth = commands.add_parser("synth", help="write the built-in synthetic dataset in a benchmark layout")
    synth.add_argument("--out", type=Path, required=True, help="folder to write the dataset file(s) into")
    synth.add_argument("--seed", type=NON_NEGATIVE, default=0, help="random seed; the same seed gives the same files")
    synth.add_argument("--format", choices=FORMATS, default="h36m", help="file layout (default: h36m)")
    synth.add_argument("--seconds", type=float, default=36.0, help="length of each sequence (default: 36)")
    synth.add_argument("--sequences", type=POSITIVE, default=3, help="sequences per subject (default: 3)")
    synth.set_defaults(action=run_synth)

    info = commands.add_parser("info", help="load a dataset and summarise its splits and windows")
    info.add_argument("path", type=Path, help="the dataset folder (or, for H36M, the .npz file)")
    info.add_argument("--dataset", choices=sorted(DATASETS), default="h36m", help="layout (default: h36m)")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_val_fraction(info)
    info.set_defaults(action=run_info)

    imp = commands.add_parser("import", help="convert a folder of BVH clips into a benchmark layout")
    imp.add_argument("src", type=Path, help="folder of .bvh files; its subfolders are the subjects")
    imp.add_argument("--out", type=Path, required=True, help="new folder to write the layout's files and manifest into")
    imp.add_argument("--layout", choices=FORMATS, required=True, help="h36m (17 joints, 50 Hz) or amass (22, 60 Hz)")
    imp.add_argument(
        "--test-subjects", nargs="+", metavar="NAME",
        help="subjects held out for test (default: a deterministic fifth of them, at least one)",
    )
    imp.add_argument(
        "--val-clips", type=float, metavar="SHARE",
        help=f"share of every training subject's clips held out whole for validation, picked by name hash "
        f"(default: {DEFAULT_VAL_CLIPS:g}; where no subject has two clips long enough for a window, one whole "
        "subject where three or more train, else the tail of each training sequence)",
    )
    imp.add_argument(
        "--val-subjects", nargs="+", metavar="NAME",
        help="training subjects held out whole for validation instead ('none': the tail of each training sequence)",
    )  # fmt: skip
    imp.add_argument(
        "--val-fraction", type=float, metavar="F",
        help="share of each training sequence's end held out for validation where no subject is, recorded "
        f"for every later use of the data (default: {DEFAULT_VAL_FRACTION})",
    )  # fmt: skip
    add_mocap_options(imp)
    add_quiet(imp)
    imp.set_defaults(action=run_import)


def describe(data: MotionData) -> dict[str, object]:
    """The dataset's summary with the body it holds and the multimodal ground truth of its test windows."""
    from swiftdiff.data.body import measure_sequences
    from swiftdiff.data.motion import SPLITS
    from swiftdiff.data.rigs import LAYOUT_ROLES

    summary = data.summary()
    sequences = [sequence.frames for split in SPLITS for sequence in data.sequences(split)]
    summary["body_m"] = {
        key: None if value is None else round(value, 3)
        for key, value in asdict(measure_sequences(sequences, LAYOUT_ROLES[data.config.name])).items()
    }
    sizes = data.multimodal_gt("test").sizes()
    summary["multimodal_gt_test"] = {
        "mean_members": round(float(sizes.mean()), 2),
        "windows_with_more_than_one": round(float((sizes > 1).mean()), 3),
    }
    return summary


def _print_summary(summary: dict[str, object]) -> None:
    print(f"dataset      {summary['dataset']}  (fingerprint {summary['fingerprint']})")
    for source in summary["sources"]:
        print(f"file         {source}")
    for split in ("train", "val", "test"):
        sequences, frames = summary["sequences"][split], summary["frames"][split]
        print(f"{split:<12} {sequences:>5} sequences {frames:>8} frames {summary['windows'][split]:>6} windows")
    print(f"validation   {summary['validation']}")
    body = summary["body_m"]
    top = body["head_top_above_head"]
    above = "" if top is None else f", head top {top:.3f} m above the head"
    print(f"body         median leg {body['leg']:.3f} m, torso {body['torso']:.3f} m, "
          f"arm span {body['arm_span']:.3f} m, height {body['height']:.3f} m (standing, along the body){above}")
    mm = summary["multimodal_gt_test"]
    share = 100 * mm["windows_with_more_than_one"]
    print(f"multimodal   {mm['mean_members']} futures per test window on average; {share:.1f}% have more than one")
    skipped = {split: count for split, count in summary["skipped_short"].items() if count}
    if skipped:
        print(f"skipped      {', '.join(f'{count} {split}' for split, count in skipped.items())} "
              "sequence(s) shorter than a window")  # fmt: skip


def run_synth(args: argparse.Namespace) -> int:
    from swiftdiff.data.synthetic import write_synthetic

    check_output_folder(args.out)
    written = write_synthetic(args.out, args.format, args.seed, args.seconds, args.sequences)
    for path in written:
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    _print_summary(describe(load_dataset(args.format, args.out)))
    return 0


def run_info(args: argparse.Namespace) -> int:
    data = load_dataset(args.dataset, args.path, args.val_fraction, named_subjects(args.val_subjects))
    print_notices(data)
    summary = describe(data)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary)
    return 0


def run_import(args: argparse.Namespace) -> int:
    from swiftdiff.data.importer import import_mocap, require_validation

    test_subjects = tuple(args.test_subjects) if args.test_subjects else None
    val_subjects = named_subjects(args.val_subjects)
    settings = replace(mocap_settings(args, args.layout), test_subjects=test_subjects, val_subjects=val_subjects,
                       val_clips=args.val_clips, val_fraction=args.val_fraction)  # fmt: skip
    manifest = import_mocap(args.src, args.out, settings, progress=not args.quiet, check=require_validation)
    for record in manifest["files"]:
        print(f"{record['file']:<28} {record['subject']:<10} {record['split']:<5} rig {record['rig']:<8} "
              f"{record['units']}, up {record['up']}, {record['rate']:g} Hz x {record['frames']} -> "
              f"{manifest['rate']} Hz x {record['frames_out']}")  # fmt: skip
    split = manifest["split"]
    tail = split.get("val_fraction", DEFAULT_VAL_FRACTION)
    if split.get("val_clips"):
        val = f"{len(split['val_clips'])} clips of the training subjects, held out whole"
    else:
        val = "subjects " + (", ".join(split["val"]) or f"none (the last {tail:.0%} of each training sequence)")
    print(f"wrote {args.out}: train subjects {', '.join(split['train'])}; validation {val}; "
          f"test subjects {', '.join(split['test'])}")  # fmt: skip
    data = load_dataset(args.layout, args.out)
    print_notices(data)
    _print_summary(describe(data))
    return 0

