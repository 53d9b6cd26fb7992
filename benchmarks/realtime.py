"""A robot's control loop at 50 Hz: test sequences of the default synthetic dataset replayed in real
time; at every tick the last t_his frames (DLow's 32 joints, world frame) go to the paper-size
SwiftDiff-balance student (10 x 768, random weights: time does not depend on them), which predicts
K = 10 futures in joint positions. Per runtime and precision: the torch path (packed, its small
operators fused where the kernels build) through `swiftdiff.load_predictor`'s `predict` (float32,
and bfloat16 where the CPU has it) and the whole one-step ONNX graph in ONNX Runtime with 1 and 2
threads (where the onnx extra is installed). It reports each tick's latency (p50, p99, max) and the
share of ticks whose prediction took longer than the 20 ms between two ticks; the goal is no misses
at p99 with the fastest accurate path.
`--student` replays a trained student first (a checkpoint `swiftdiff-study export` wrote, e.g. the
best of a realtime study), on the runtime its `predict` picks, as a deployment would run it.

    python -m benchmarks.realtime [--smoke] [--seconds S] [--samples K] [--student FILE]
"""

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from benchmarks.machine import RESULTS, append_results, markdown_table
from swiftdiff.api import MotionPredictor
from swiftdiff.checkpoint import Checkpoint, load_checkpoint
from swiftdiff.data import H36M_CONFIG, preset_data
from swiftdiff.data.h36m import read_h36m_file
from swiftdiff.errors import SwiftDiffError
from swiftdiff.export.graph import export_onnx
from swiftdiff.locations import DEFAULT_HOME
from swiftdiff.models import SwiftDiffConfig, build_denoiser
from swiftdiff.models.fused import load_fused_kernels
from swiftdiff.models.packed import packing_available
from swiftdiff.prediction import Predictor
from swiftdiff.presets import H36M, TINY

TICK_S = 1 / 50  # the control loop's period and each prediction's deadline

Step = Callable[[np.ndarray, np.random.Generator], np.ndarray]  # history (t_his, 32, 3) -> futures


def student(smoke: bool) -> Checkpoint:
    layers, dim = (2, 32) if smoke else (10, 768)
    config = SwiftDiffConfig(input_feats=48, num_layers=layers, latent_dim=dim)
    torch.manual_seed(0)
    model = build_denoiser(config)
    for parameter in model.parameters():  # the zero-initialised output layer would make every output 0
        parameter.data.normal_(0.0, 0.02)
    return Checkpoint("student", config, "h36m", H36M.teacher_steps, model.state_dict())


def torch_step(checkpoint: Checkpoint, precision: str, samples: int) -> Step:
    predictor = MotionPredictor(Predictor.from_checkpoint(checkpoint, torch.device("cpu"), precision), "h36m")
    return lambda history, rng: predictor.predict(history, samples=samples, seed=int(rng.integers(2**31)))


def deployed_step(checkpoint: Checkpoint, samples: int, cache: Path) -> Step:
    predictor = MotionPredictor(Predictor.from_checkpoint(checkpoint, torch.device("cpu")), checkpoint.dataset,
                                runtime="auto", onnx_cache=cache)  # fmt: skip
    predictor.runtime_for(1, samples)  # exports and checks its ONNX graph now, where it serves, not in a tick
    return lambda history, rng: predictor.predict(history, samples=samples, seed=int(rng.integers(2**31)))


def onnx_step(path: Path, threads: int, predictor: MotionPredictor, samples: int) -> Step:
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
    session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    eps_shape, noise_shape = predictor.noise_shapes(1, samples)

    def step(history: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        feeds = {
            "history": history[None].astype(np.float32),
            "eps": rng.standard_normal(eps_shape, dtype=np.float32),
            "inpaint_noise": rng.standard_normal(noise_shape, dtype=np.float32),
        }
        return session.run(None, feeds)[0][0]

    return step


def replay(step: Step, sequences: list[np.ndarray], seconds: float, t_his: int) -> np.ndarray:
    """Latency of every tick of `seconds` of real-time replay, in seconds. A tick starts on its
    schedule, or at once when the previous prediction overran it."""
    rng = np.random.default_rng(0)
    frames = [(sequence, end) for sequence in sequences for end in range(t_his, len(sequence) + 1)]
    ticks = min(len(frames), round(seconds / TICK_S))
    for sequence, end in frames[:3]:  # warm-up, untimed
        step(sequence[end - t_his : end], rng)
    latencies = np.empty(ticks)
    start = time.perf_counter()
    for tick, (sequence, end) in enumerate(frames[:ticks]):
        wait = start + tick * TICK_S - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        begin = time.perf_counter()
        step(sequence[end - t_his : end], rng)
        latencies[tick] = time.perf_counter() - begin
    return latencies


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="a tiny model and two seconds: checks the script works")
    parser.add_argument("--seconds", type=float, default=20.0, help="seconds of replay per runtime (default: 20)")
    parser.add_argument("--samples", type=int, default=10, help="K futures per tick (default: 10)")
    parser.add_argument("--student", type=Path, help="a trained H36M student's checkpoint, replayed first")
    parser.add_argument("--results", type=Path, default=RESULTS, help=f"file to append to (default: {RESULTS})")
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args(argv)
    seconds = 2.0 if args.smoke else args.seconds
    data = preset_data(TINY, None, home=Path(DEFAULT_HOME))  # the default synthetic dataset, generated if absent
    content = read_h36m_file(data.sources[0])
    sequences = [frames for subject in ("S9", "S11") for frames in content[subject].values()]
    checkpoint = student(args.smoke)
    folder = tempfile.TemporaryDirectory()
    steps: dict[str, Step] = {}
    trained_size = None
    if args.student is not None:
        try:
            trained = load_checkpoint(args.student)
        except SwiftDiffError as error:
            parser.error(f"--student: {error}")
        if trained.dataset != "h36m":
            parser.error(f"--student: {args.student} is a {trained.dataset} student; the replay is of H36M's joints")
        trained_size = f"{trained.model_config.num_layers}x{trained.model_config.latent_dim}"
        steps[f"{trained_size} student ({args.student.name}), predict"] = deployed_step(
            trained, args.samples, Path(folder.name) / "student"
        )
    form = "torch fused" if load_fused_kernels() else "torch packed"  # what predict runs here
    steps[f"{form}, float32"] = torch_step(checkpoint, "float32", args.samples)
    if packing_available("bfloat16"):
        steps[f"{form}, bfloat16"] = torch_step(checkpoint, "bfloat16", args.samples)
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        print("no onnxruntime here (the onnx extra): ONNX Runtime rows skipped", flush=True)
    else:
        path = export_onnx(checkpoint, Path(folder.name) / "balance.onnx")
        reference = MotionPredictor(Predictor.from_checkpoint(checkpoint, torch.device("cpu")), "h36m")
        for threads in (1, 2):
            steps[f"ONNX Runtime, {threads} thread{'s' if threads > 1 else ''}"] = onnx_step(
                path, threads, reference, args.samples
            )
    header = ["runtime", "ticks", "p50 (ms)", "p99 (ms)", "max (ms)", "missed 20 ms"]
    rows = []
    for name, step in steps.items():
        latencies = replay(step, sequences, seconds, H36M_CONFIG.t_his)
        p50, p99 = np.percentile(latencies, [50, 99]) * 1e3
        missed = float(np.mean(latencies > TICK_S))
        rows.append([name, str(len(latencies)), f"{p50:.2f}", f"{p99:.2f}", f"{latencies.max() * 1e3:.2f}",
                     f"{missed:.1%}"])  # fmt: skip
        print(f"{name}: p50 {p50:.2f} ms, p99 {p99:.2f} ms, missed {missed:.1%}", flush=True)
    folder.cleanup()
    size = "2x32" if args.smoke else "10x768"
    table = markdown_table(header, rows)
    print("\n" + table)
    if not args.no_record:
        smoke = " (smoke)" if args.smoke else ""
        trained = f"a trained {trained_size} student beside " if trained_size else ""
        title = f"Real-time loop{smoke}: {trained}SwiftDiff-balance {size}, K = {args.samples}, 50 Hz"
        notes = f"{seconds:.0f} s of replay per runtime; a miss is a tick whose prediction took over 20 ms."
        append_results(title, table, notes, args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
