"""`swiftdiff-study predict`: sampled futures of observed positions, from any checkpoint."""

import argparse
import zipfile
from pathlib import Path

import numpy as np

from swiftdiff.cli.common import (
    NON_NEGATIVE,
    POSITIVE,
    add_mocap_options,
    add_precision,
    check_output_file,
    mocap_settings,
)
from swiftdiff.device import RUNTIMES
from swiftdiff.errors import SwiftDiffError
from swiftdiff.files import written_whole

INPUT_KEY = "history"


def register(subparsers: argparse._SubParsersAction) -> None:
    predict = subparsers.add_parser("predict", help="sampled futures of observed joint positions, from a checkpoint")
    predict.add_argument("--checkpoint", type=Path, required=True, help="a student, exported trial or teacher")
    predict.add_argument(
        "--input", type=Path, required=True,
        help=f"a .npy of positions in metres, (T, J, 3) or (B, T, J, 3) with T >= t_his (the last t_his frames "
        f"are the history), a .npz holding one such array (or one named '{INPUT_KEY}'), or a .bvh clip "
        "(converted as `data import` would, at the model's rate; its last t_his frames are the history)",
    )  # fmt: skip
    predict.add_argument("--samples", type=POSITIVE, default=10, help="K futures per history (default: 10)")
    predict.add_argument("--seed", type=NON_NEGATIVE, help="noise seed: the same seed gives the same futures")
    predict.add_argument("--out", type=Path, required=True, help="the .npz to write (futures and metadata)")
    predict.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default: cpu)")
    add_precision(predict, "how the network runs")
    predict.add_argument(
        "--runtime", choices=RUNTIMES, default="auto",
        help="auto (default): ONNX Runtime on the CPU for B x K <= 2, where it was measured faster and the onnx "
        "extra is installed, torch otherwise; or force torch or onnx",
    )  # fmt: skip
    add_mocap_options(predict)
    predict.set_defaults(action=run_predict)


def read_positions(path: Path) -> np.ndarray:
    """The array of a .npy, or of a .npz's only array (or its 'history'), read without pickles."""
    if path.is_dir():
        raise SwiftDiffError(f"--input {path} is a folder: give a .npy, .npz or .bvh file")
    if not path.is_file():
        raise SwiftDiffError(f"input not found: {path}")
    try:
        loaded = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        if "pickle" in reason:  # numpy's advice to load it unsafely is not ours to give
            reason = "it holds pickled Python objects, which are never read"
        raise SwiftDiffError(f"{path}: not a readable .npy or .npz of positions ({reason})") from None
    if isinstance(loaded, np.ndarray):
        return loaded
    with loaded:
        names = list(loaded.files)
        if INPUT_KEY in names:
            return loaded[INPUT_KEY]
        if len(names) != 1:
            listed = ", ".join(names)
            raise SwiftDiffError(f"{path}: holds {len(names)} arrays ({listed}); name the history '{INPUT_KEY}'")
        return loaded[names[0]]


def run_predict(args: argparse.Namespace) -> int:
    from swiftdiff.api import load_predictor
    from swiftdiff.data.importer import convert_file, given_scale

    given_scale(args.units)  # refused whatever the input, not only where a BVH reads it
    if args.out.suffix != ".npz":
        raise SwiftDiffError(f"--out must be a .npz file, got {args.out}")
    check_output_file(args.out)
    predictor = load_predictor(args.checkpoint, device=args.device, precision=args.precision, runtime=args.runtime)
    if args.input.suffix.lower() == ".bvh":
        positions, _ = convert_file(args.input, mocap_settings(args, predictor.config.name))
    else:
        positions = read_positions(args.input)
    if positions.ndim not in (3, 4) or positions.shape[-3] < predictor.t_his:
        raise SwiftDiffError(
            f"{args.input}: positions must be (T, J, 3) or (B, T, J, 3) with T >= {predictor.t_his} frames, "
            f"got shape {positions.shape}"
        )
    history = positions[..., -predictor.t_his :, :, :]
    futures = predictor.predict(history, samples=args.samples, seed=args.seed)
    runtime = predictor.runtime_for(1 if history.ndim == 3 else len(history), args.samples, history.shape[-2])
    with written_whole(args.out) as partial:
        np.savez(
            partial, futures=futures, history=history, dataset=predictor.config.name, t_his=predictor.t_his,
            t_pred=predictor.t_pred, fps=predictor.fps, samples=args.samples,
            seed=-1 if args.seed is None else args.seed, checkpoint=str(args.checkpoint), input=str(args.input),
            runtime=runtime,
        )  # fmt: skip
    print(f"wrote {args.out}: futures {futures.shape} ({predictor.t_pred} frames at {predictor.fps} Hz, {runtime})")
    return 0
