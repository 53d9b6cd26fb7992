"""The paper-size balance student's network (10 x 768, H36M's 48 features; random weights) in the
forms that fuse the work between its matrix products, against today's packed path, timed
interleaved so a drifting host slows every form alike:

- packed: `PackedSwiftDiff` scripted, what `predict` runs (swiftdiff/models/packed.py);
- oneDNN Graph: the module traced, frozen and run with TorchScript's oneDNN Graph fusion
  (`torch.jit.enable_onednn_fusion`), which groups layer norms, GELUs and element-wise chains with
  the products around them;
- ONNX Runtime: the module exported alone, at ONNX Runtime's highest graph optimisation level;
- ONNX Runtime, transformer optimizer: the same graph through `onnxruntime.transformers`'
  optimizer first (its LayerNormalization, Gelu, BiasGelu and SkipLayerNormalization fusions);
- fused kernels: the packed form with the work between its products in the C++ kernels built
  here (swiftdiff/models/fused.py), what `predict` runs where they build;
- where the CPU has bfloat16 products, the packed form and the fused kernels again with them, timed
  interleaved with each other.

Each row: the network's median time for K samples of one observation (batch K), its ratio to the
packed form's in the same precision, its floor (the module's floating-point operations over the
square matrix product's rate in that precision, measured around the row's group) and the largest
difference from the module's output, relative to the output's size.

    python -m benchmarks.fusion [--smoke] [--samples 1 10 50] [--runs 30]
"""

import argparse
import statistics
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from benchmarks.latency import Rates
from benchmarks.machine import RESULTS, append_results, describe, markdown_table
from swiftdiff.data import H36M_CONFIG
from swiftdiff.dct import N_PRE
from swiftdiff.export.graph import write_onnx
from swiftdiff.models import SwiftDiffDenoiser
from swiftdiff.models.fused import FusedSwiftDiff, load_fused_kernels, why_not_fused
from swiftdiff.models.packed import PackedSwiftDiff, packing_available

Network = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def balance_student(smoke: bool) -> SwiftDiffDenoiser:
    torch.manual_seed(0)
    layers, dim = (2, 32) if smoke else (10, 768)
    model = SwiftDiffDenoiser(input_feats=H36M_CONFIG.input_feats, num_frames=N_PRE, num_layers=layers, latent_dim=dim)
    for parameter in model.parameters():  # the zero-initialised output layer would make every output 0
        parameter.data.normal_(0.0, 0.02)
    return model.eval()


class OneDnnGraph:
    """The frozen trace run with oneDNN Graph fusion on: the fusion pass runs on the profiling
    executor's second call at a shape, so the flag is on around every call (and off for the other
    forms, which are TorchScript too). `fused_groups`: how many fused groups the example's graph ran."""

    def __init__(self, model: SwiftDiffDenoiser, example: tuple[torch.Tensor, ...]) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.trace = torch.jit.freeze(torch.jit.trace(model, example, check_trace=False))
        with torch.inference_mode():
            for _ in range(3):
                self(*example)
        self.fused_groups = str(torch.jit.last_executed_optimized_graph()).count("prim::oneDNNFusionGroup")

    def __call__(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        torch.jit.enable_onednn_fusion(True)
        try:
            return self.trace(x, t, cond)
        finally:
            torch.jit.enable_onednn_fusion(False)


def export_network(model: SwiftDiffDenoiser, path: Path) -> Path:
    """The network alone as an ONNX graph of a dynamic batch (t, never read, is dropped by the exporter)."""
    shape = (2, N_PRE, model.input_feats)
    example = (torch.randn(shape), torch.zeros(2), torch.randn(shape))
    batch = torch.export.Dim("batch")
    return write_onnx(model, example, path, {"x": {0: batch}, "t": {0: batch}, "cond": {0: batch}}, outputs=["noise"])


def transformer_optimized(graph: Path, out: Path) -> tuple[Path, dict[str, int]]:
    """The graph through ONNX Runtime's transformer optimizer, and the fused operators it made."""
    from onnxruntime.transformers.optimizer import optimize_model

    optimized = optimize_model(str(graph), model_type="bert", num_heads=0, hidden_size=0, opt_level=0)
    optimized.save_model_to_file(str(out))
    return out, {name: count for name, count in optimized.get_fused_operator_statistics().items() if count}


class OnnxNetwork:
    def __init__(self, graph: Path) -> None:
        import onnxruntime

        options = onnxruntime.SessionOptions()
        options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.intra_op_num_threads, options.inter_op_num_threads = torch.get_num_threads(), 1
        self.session = onnxruntime.InferenceSession(str(graph), options, providers=["CPUExecutionProvider"])
        self.inputs = {put.name for put in self.session.get_inputs()}  # t, never read, is not one

    def __call__(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        feeds = {name: value.numpy() for name, value in (("x", x), ("t", t), ("cond", cond)) if name in self.inputs}
        return torch.from_numpy(self.session.run(None, feeds)[0])


def network_flops(model: SwiftDiffDenoiser, example: tuple[torch.Tensor, ...]) -> int:
    with FlopCounterMode(display=False) as counter, torch.inference_mode():
        model(*example)
    return counter.get_total_flops()


SETTLE_S = 0.05  # longer than any runtime here spins after its last call


def interleaved(forms: dict[str, Network], example: tuple[torch.Tensor, ...], runs: int) -> dict[str, float]:
    """Median seconds of each form, each in turn per run, after warm-up calls. ONNX Runtime's and
    OpenMP's threads spin for a while after their work and would take the cores from whichever form
    came next (the fused kernels at K = 10 took 1.8x their time alone after ONNX Runtime's): a pause
    lets them sleep, and each timed call follows an untimed one of its own form."""
    timings: dict[str, list[float]] = {name: [] for name in forms}
    with torch.inference_mode():
        for network in forms.values():
            for _ in range(3):
                network(*example)
        for _ in range(runs):
            for name, network in forms.items():
                time.sleep(SETTLE_S)
                network(*example)
                start = time.perf_counter()
                network(*example)
                timings[name].append(time.perf_counter() - start)
    return {name: statistics.median(seconds) for name, seconds in timings.items()}


def relative_difference(got: torch.Tensor, expected: torch.Tensor) -> float:
    return ((got - expected).abs().max() / expected.abs().max()).item()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="a 2 x 32 network and few runs: checks the script works")
    parser.add_argument("--samples", type=int, nargs="+", default=[1, 10, 50], help="K values (default: 1 10 50)")
    parser.add_argument("--runs", type=int, default=30, help="timed calls of each form per K (default: 30)")
    parser.add_argument("--results", type=Path, default=RESULTS, help=f"file to append to (default: {RESULTS})")
    args = parser.parse_args(argv)
    runs = 3 if args.smoke else args.runs
    rates = Rates(torch.device("cpu"), 256 if args.smoke else 1024)
    print(describe(), flush=True)
    model = balance_student(args.smoke)
    fused = load_fused_kernels()
    precisions = ["float32", "bfloat16"] if packing_available("bfloat16") else ["float32"]
    rows: list[list[str]] = []
    notes = [] if fused else [f"No fused kernels: {why_not_fused()}."]
    with tempfile.TemporaryDirectory() as folder:
        generator = torch.Generator().manual_seed(0)
        exported = export_network(model, Path(folder) / "network.onnx")
        optimized, fusions = transformer_optimized(exported, Path(folder) / "optimized.onnx")
        notes.append("The transformer optimizer's fusions: "
                     + (", ".join(f"{name} {count}" for name, count in fusions.items()) or "none") + ".")  # fmt: skip
        for samples in args.samples:
            shape = (samples, N_PRE, model.input_feats)
            example = (torch.randn(shape, generator=generator), torch.zeros(samples),
                       torch.randn(shape, generator=generator))  # fmt: skip
            onednn = OneDnnGraph(model, example)
            notes.append(f"K = {samples}: oneDNN Graph ran {onednn.fused_groups} fused groups.")
            with torch.inference_mode():
                expected = model(*example)
            for precision in precisions:
                packed = PackedSwiftDiff(model, precision=precision)
                forms: dict[str, Network] = {"packed": torch.jit.script(packed)}
                if precision == "float32":
                    forms |= {"oneDNN Graph": onednn, "ONNX Runtime": OnnxNetwork(exported),
                              "ONNX Runtime, transformer optimizer": OnnxNetwork(optimized)}  # fmt: skip
                if fused:
                    forms["fused kernels"] = torch.jit.script(FusedSwiftDiff(packed))
                with torch.inference_mode():
                    differences = {name: relative_difference(form(*example), expected) for name, form in forms.items()}
                seconds, rate = rates.around(precision, lambda: interleaved(forms, example, runs))  # noqa: B023
                floor = network_flops(model, example) / rate
                for name, median in seconds.items():
                    rows.append([str(samples), precision, name, f"{median * 1e3:.2f}",
                                 f"{median / seconds['packed']:.3f}", f"{floor * 1e3:.3g}", f"{median / floor:.2f}",
                                 f"{differences[name]:.1e}"])  # fmt: skip
                    print(" | ".join(rows[-1]), flush=True)
    header = ["K", "precision", "form", "network (ms)", "/ packed", "floor (ms)", "time / floor",
              "largest difference / output"]  # fmt: skip
    table = markdown_table(header, rows)
    notes.append(f"Matrix-multiply rate measured around each group's timings: {rates.summary()}; {runs} calls of "
                 f"each form per K, interleaved within its precision.")  # fmt: skip
    print("\n" + table + "\n\n" + "\n".join(notes))
    append_results("The balance student's network fused" + (" (smoke)" if args.smoke else ""), table,
                   "\n".join(notes), args.results)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
