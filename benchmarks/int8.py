"""int8 students, measured: SwiftDiff with dynamically quantised linear layers (int8 weights,
activations quantised per call), in torch (`torch.ao.quantization.quantize_dynamic`, fbgemm) and
in ONNX Runtime (`onnxruntime.quantization.quantize_dynamic` on the whole one-step graph), against
the float32 path each replaces.

Speed: the paper-size SwiftDiff-balance (10 x 768, random weights: time does not depend on them),
one observation and K samples: the packed float32 student against torch's int8 one through
`Predictor.predict`, and the float32 ONNX graph against its int8 form from joints to joints (2
threads); each pair timed interleaved, so a drifting host slows both alike.
Accuracy: a trained student (`--student`, a checkpoint `swiftdiff-study export` wrote; default:
the tiny preset's own, distilled here against the bundled teacher) on the test split, float32
against torch's int8: ADE-B and APD (K = the preset's evaluation samples).

    python -m benchmarks.int8 [--smoke] [--student FILE] [--data DIR] [--samples 1 10 50]
"""

import argparse
import statistics
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch import nn

from benchmarks.latency import build, cases, joint_inputs
from benchmarks.machine import RESULTS, append_results, describe, markdown_table
from benchmarks.stage2 import teacher_and_data
from swiftdiff.checkpoint import Checkpoint, load_checkpoint
from swiftdiff.data import MotionData, preset_data
from swiftdiff.data.layouts import LAYOUTS
from swiftdiff.distill import distill_student, student_run
from swiftdiff.export.graph import export_onnx
from swiftdiff.locations import DEFAULT_HOME
from swiftdiff.prediction import Predictor, evaluate
from swiftdiff.presets import MICRO, TINY, Preset

CPU = torch.device("cpu")
SHIP_SPEEDUP, SHIP_ADE_CHANGE = 1.3, 0.01  # the bar a `precision: int8` option must clear


def quantised(predictor: Predictor) -> Predictor:
    """The same student with its channel-mixing layers in int8 (weights once, activations per call):
    almost all of its arithmetic. The embeddings and the output layer stay float32: the condition's
    DCT coefficients span orders of magnitude (the first is the pose itself), which one per-tensor
    int8 scale cannot hold; quantised too, they moved a trained 1 x 704 student's test ADE-B by
    +121 % (benchmarks/RESULTS.md)."""
    channel_mixing = {
        name for name, module in predictor.model.named_modules()
        if isinstance(module, nn.Linear) and ".mlp_block_channel_mixing." in name
    }  # fmt: skip
    with warnings.catch_warnings():  # torch 2.13 points to torchao for this; the project pins 2.13
        warnings.simplefilter("ignore")
        model = torch.ao.quantization.quantize_dynamic(predictor.model, channel_mixing, dtype=torch.qint8)
    return Predictor(model, predictor.sampler, predictor.config)


def interleaved(calls: dict[str, Callable[[], object]], runs: int) -> dict[str, float]:
    """Median seconds of each call, the calls taken in turn `runs` times after three warm-ups."""
    for call in calls.values():
        for _ in range(3):
            call()
    timings: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(runs):
        for name, call in calls.items():
            start = time.perf_counter()
            call()
            timings[name].append(time.perf_counter() - start)
    return {name: statistics.median(values) for name, values in timings.items()}


def one_prediction(predictor: Predictor, samples: int) -> Callable[[], object]:
    x_obs = torch.zeros(1, predictor.config.t_his, predictor.config.input_feats)
    return lambda: predictor.predict(x_obs, samples, torch.Generator().manual_seed(0))


def onnx_session(path: Path):
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = 2, 1
    return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def speed_rows(smoke: bool, samples: list[int], runs: int, folder: Path) -> list[list[str]]:
    """Per K: torch float32 / int8 and ONNX Runtime float32 / int8 times, and each speed-up."""
    config, teacher_steps, models = cases("h36m", smoke, CPU)
    balance = build(models[4], config, teacher_steps, CPU)
    torch_int8 = quantised(balance)
    sessions = {}
    try:
        from onnxruntime.quantization import QuantType, quantize_dynamic
    except ImportError:
        print("no onnxruntime here (the onnx extra): ONNX Runtime rows skipped", flush=True)
    else:
        graph = export_onnx(Checkpoint("student", balance.model.config, "h36m", teacher_steps,
                                       balance.model.state_dict()), folder / "float32.onnx")  # fmt: skip
        quantize_dynamic(str(graph), str(folder / "int8.onnx"), weight_type=QuantType.QInt8)
        sessions = {precision: onnx_session(folder / f"{precision}.onnx") for precision in ("float32", "int8")}
    joints = max(layout.num_joints for layout in LAYOUTS["h36m"])
    rows = []
    for k in samples:
        forms = {"torch float32": one_prediction(balance, k), "torch int8": one_prediction(torch_int8, k)}
        times = interleaved(forms, runs)
        row = [str(k), f"{times['torch float32'] * 1e3:.2f}", f"{times['torch int8'] * 1e3:.2f}",
               f"{times['torch float32'] / times['torch int8']:.2f}x"]  # fmt: skip
        if sessions:
            feeds = joint_inputs(balance, joints, k)
            onnx = interleaved({name: partial(session.run, None, feeds) for name, session in sessions.items()}, runs)
            outputs = {name: session.run(None, feeds)[0] for name, session in sessions.items()}
            moved = np.abs(outputs["int8"] - outputs["float32"]).max() / np.abs(outputs["float32"]).max()
            row += [f"{onnx['float32'] * 1e3:.2f}", f"{onnx['int8'] * 1e3:.2f}",
                    f"{onnx['float32'] / onnx['int8']:.2f}x", f"{moved:.1e}"]  # fmt: skip
        else:
            row += ["-"] * 4
        rows.append(row)
        print(" | ".join(row), flush=True)
    return rows


def student_and_data(args: argparse.Namespace, folder: Path) -> tuple[Checkpoint, MotionData, Preset]:
    """The student to judge, the data it was trained on, and its preset."""
    preset = MICRO if args.smoke else TINY
    if args.student is not None:
        return load_checkpoint(args.student), preset_data(preset, args.data, home=args.home), preset
    teacher, data = teacher_and_data(preset, args, folder)
    result = distill_student(teacher, data, student_run(preset), device=CPU, seed=0, progress=False)
    return result.checkpoint, data, preset


def accuracy_rows(args: argparse.Namespace, folder: Path) -> tuple[list[list[str]], float]:
    checkpoint, data, preset = student_and_data(args, folder)
    float32 = Predictor.from_checkpoint(checkpoint, CPU)
    results = {
        "float32": evaluate(float32, data, samples=preset.eval_samples, progress=False),
        "int8": evaluate(quantised(float32), data, samples=preset.eval_samples, progress=False),
    }
    layers, dim = checkpoint.model_config.num_layers, checkpoint.model_config.latent_dim
    reference = results["float32"]
    rows = [[f"{layers} x {dim}", name, f"{result['ADE-B']:.4f}", f"{result['APD']:.4f}",
             f"{result['ADE-B'] / reference['ADE-B'] - 1:+.2%}", f"{result['APD'] / reference['APD'] - 1:+.2%}"]
            for name, result in results.items()]  # fmt: skip
    return rows, results["int8"]["ADE-B"] / reference["ADE-B"] - 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="tiny models and few runs: checks the script works")
    parser.add_argument("--student", type=Path, help="a trained student's checkpoint (default: distil the tiny one)")
    parser.add_argument("--data", type=Path, help="the dataset the student was trained on (default: the synthetic)")
    parser.add_argument("--home", type=Path, default=Path(DEFAULT_HOME), help="where the synthetic default lives")
    parser.add_argument("--samples", type=int, nargs="+", default=[1, 10, 50], help="K values (default: 1 10 50)")
    parser.add_argument("--runs", type=int, default=40, help="interleaved timed runs per K (default: 40)")
    parser.add_argument("--results", type=Path, default=RESULTS, help=f"file to append to (default: {RESULTS})")
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args(argv)
    print(describe(CPU), flush=True)
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        speed = speed_rows(args.smoke, args.samples, 3 if args.smoke else args.runs, folder)
        accuracy, ade_change = accuracy_rows(args, folder)
    speed_table = markdown_table(
        ["K", "torch float32 (ms)", "torch int8 (ms)", "speed-up", "ONNX float32 (ms)", "ONNX int8 (ms)", "speed-up",
         "ONNX int8 output moved"], speed)  # fmt: skip
    accuracy_table = markdown_table(["student", "precision", "test ADE-B", "test APD", "ADE-B change", "APD change"],
                                    accuracy)  # fmt: skip
    slowest = min(float(row[3].rstrip("x")) for row in speed)
    verdict = (f"torch int8 is at least {slowest:.2f}x the float32 speed over K = {' '.join(map(str, args.samples))} "
               f"and moves test ADE-B by {ade_change:+.2%}: the bar to ship `precision: int8` is {SHIP_SPEEDUP}x and "
               f"{SHIP_ADE_CHANGE:.0%}: " + ("met" if slowest >= SHIP_SPEEDUP and abs(ade_change) <= SHIP_ADE_CHANGE
                                           else "not met"))  # fmt: skip
    print("\n" + speed_table + "\n\n" + accuracy_table + "\n\n" + verdict)
    if not args.no_record:
        size = "2x32" if args.smoke else "10x768"
        smoke = " (smoke)" if args.smoke else ""
        title = f"int8 students{smoke}: SwiftDiff-balance {size} speed, a trained student's accuracy"
        append_results(title, speed_table + "\n\n" + accuracy_table, verdict, args.results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
