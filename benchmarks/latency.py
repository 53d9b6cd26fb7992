"""Inference latency at the paper's sizes (random weights: time does not depend on them): the
100-step TransFusion, the S-step teacher, the one-step TransFusion, SwiftDiff and
SwiftDiff-balance, for one observation and K samples, through the same `Predictor.predict` that
`evaluate` and the search time; SwiftDiff-balance also as the plain module (what packing gains)
and in bfloat16, and from joints to joints: `load_predictor`'s `predict` on torch and with its
automatic runtime, and the whole one-step ONNX graph in ONNX Runtime with 1 and 2 threads, where
the onnx extra is installed (`--runtimes`: only these). On CUDA every one-step model is also timed
as a captured CUDA graph, replayed. Each time is shown beside its speed-up
over the teacher and its floor: the model's floating-point operations over this machine's
matrix-multiply rate in the row's precision, measured just before and just after the row's timing
(the better of the two: a virtual machine's speed drifts with its neighbours by tens of per cent
within minutes, so a rate taken once at the start would judge later rows against another minute).

    python -m benchmarks.latency [--smoke] [--device cpu|cuda] [--threads N] [--samples 1 10 50] [--runtimes]
"""

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from benchmarks.machine import RESULTS, append_results, describe, markdown_table
from swiftdiff.api import MotionPredictor
from swiftdiff.data import AMASS_CONFIG, H36M_CONFIG, DatasetConfig
from swiftdiff.data.layouts import LAYOUTS
from swiftdiff.dct import N_PRE
from swiftdiff.device import PRECISIONS, resolve_device
from swiftdiff.models import SwiftDiffDenoiser, TransFusionDenoiser
from swiftdiff.models.blocks import NUM_TOKENS
from swiftdiff.models.fused import load_fused_kernels, why_not_fused
from swiftdiff.models.packed import PackedSwiftDiff, gelu_fuses, packing_available
from swiftdiff.prediction import Predictor
from swiftdiff.presets import AMASS, H36M
from swiftdiff.timing import time_predictions

TARGET_REALTIME_S = 0.020  # one frame at 50 Hz
TARGET_FLOOR_FACTOR = 2.0
TARGET_SPEEDUP = 25.0


@dataclass(frozen=True)
class Case:
    name: str
    kind: str  # 'transfusion' or 'swiftdiff'
    config: dict
    num_steps: int
    precision: str = "float32"
    final: bool = True  # False: the module as it trains, not the packed or traced inference form


def cases(dataset: str, smoke: bool, device: torch.device) -> tuple[DatasetConfig, int, list[Case]]:
    """The models of the paper's Tables I-III for one dataset: (config, teacher steps, cases); the
    balance student also as the plain module, and in bfloat16 where `device` has the packed path."""
    config, preset = (H36M_CONFIG, H36M) if dataset == "h36m" else (AMASS_CONFIG, AMASS)
    teacher = {**asdict(preset.teacher), "dropout": 0.0}
    winners = {"h36m": {"SwiftDiff": (12, 768), "SwiftDiff-balance": (10, 768)},
               "amass": {"SwiftDiff": (16, 896), "SwiftDiff-balance": (10, 896)}}[dataset]  # fmt: skip
    steps, long_run = preset.teacher_steps, 100
    if smoke:
        teacher = dict(latent_dim=32, num_layers=1, num_heads=2, ff_size=64, dropout=0.0)
        winners = {name: (2, 32) for name in winners}
        steps, long_run = 4, 5
    students = [
        Case(f"{name} ({layers}x{dim})", "swiftdiff", {"num_layers": layers, "latent_dim": dim, "dropout": 0.0}, 1)
        for name, (layers, dim) in winners.items()
    ]
    balance = students[-1]
    variants = [Case(f"{balance.name}, module", "swiftdiff", balance.config, 1, final=False)]
    if device.type == "cpu" and packing_available("bfloat16"):
        variants.append(Case(f"{balance.name}, bfloat16", "swiftdiff", balance.config, 1, precision="bfloat16"))
    return config, steps, [
        Case(f"TransFusion ({long_run} steps)", "transfusion", teacher, long_run),
        Case(f"Teacher ({steps} steps)", "transfusion", teacher, steps),
        Case("One-step TransFusion", "transfusion", teacher, 1),
        *students,
        *variants,
    ]


def build(case: Case, config: DatasetConfig, teacher_steps: int, device: torch.device) -> Predictor:
    torch.manual_seed(0)
    common = {"input_feats": config.input_feats, "num_frames": N_PRE}
    model = (TransFusionDenoiser if case.kind == "transfusion" else SwiftDiffDenoiser)(**common, **case.config)
    for parameter in model.parameters():  # the zero-initialised output layer would make every output 0
        parameter.data.normal_(0.0, 0.02)
    predictor = Predictor.for_model(
        model, config, num_steps=case.num_steps, teacher_steps=teacher_steps, device=device, precision=case.precision
    )
    return predictor if case.final else Predictor(predictor.model, predictor.sampler, predictor.config)


def flops(predictor: Predictor, samples: int) -> int:
    """Counted on the module itself: the counter does not see inside a frozen trace."""
    eager = Predictor(predictor.model, predictor.sampler, predictor.config)
    x_obs = torch.zeros(1, eager.config.t_his, eager.config.input_feats)
    with FlopCounterMode(display=False) as counter:
        eager.predict(x_obs, samples, torch.Generator().manual_seed(0))
    return counter.get_total_flops()


@torch.inference_mode()
def matmul_rate(device: torch.device, size: int = 1024, runs: int = 20, dtype: torch.dtype = torch.float32) -> float:
    """Floating-point operations per second of a square matrix product, the best of `runs`; on the
    CPU the better of torch's matmul and oneDNN's product with its weight packed, the one the
    packed student runs: on an AMD EPYC with AVX-512, torch's float32 matmul (MKL) ran at 0.58x
    oneDNN's, and a floor from it alone sat below what the student's products reach."""
    a = torch.randn(size, size, device=device, dtype=dtype)
    b = torch.randn(size, size, device=device, dtype=dtype)
    products = [lambda: a @ b]
    if device.type == "cpu" and packing_available("float32" if dtype == torch.float32 else "bfloat16"):
        packed = torch.ops.mkldnn._reorder_linear_weight(b)
        products.append(lambda: torch.ops.mkldnn._linear_pointwise(a, packed, None, "none", [], ""))
    synchronize = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    best = float("inf")
    for product in products:
        for _ in range(3):
            product()
        for _ in range(runs):
            synchronize()
            start = time.perf_counter()
            product()
            synchronize()
            best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best


class Rates:
    """This machine's matrix-multiply rate per precision, measured on request, with the range seen."""

    def __init__(self, device: torch.device, size: int) -> None:
        self.device, self.size = device, size
        self.seen: dict[str, list[float]] = {name: [] for name in PRECISIONS}

    def now(self, precision: str) -> float:
        rate = matmul_rate(self.device, size=self.size, runs=5, dtype=getattr(torch, precision))
        self.seen[precision].append(rate)
        return rate

    def around(self, precision: str, measure: Callable[[], float]) -> tuple[float, float]:
        """`measure()`'s seconds and the better of the rates measured just before and just after it."""
        before = self.now(precision)
        seconds = measure()
        return seconds, max(before, self.now(precision))

    def summary(self) -> str:
        return ", ".join(f"{name} {min(rates) / 1e9:.1f}-{max(rates) / 1e9:.1f} GFLOP/s"
                         for name, rates in self.seen.items() if rates)  # fmt: skip


def timed(predictor: Predictor, samples: int, runs: int, budget_s: float) -> tuple[float, int]:
    """Median seconds per prediction, with fewer runs for the slowest models so each takes about
    `budget_s` (at least 3 runs after one warm-up call)."""
    x_obs = torch.zeros(1, predictor.config.t_his, predictor.config.input_feats)
    start = time.perf_counter()
    predictor.predict(x_obs, samples, torch.Generator().manual_seed(0))
    single = time.perf_counter() - start
    runs = max(3, min(runs, int(budget_s / max(single, 1e-9))))
    warmup = 1 if single > 0.5 else 3
    return time_predictions(predictor, samples=samples, runs=runs, warmup=warmup).median, runs


CHANNEL_PRODUCT = "mkldnn::_linear_pointwise"  # the packed student's channel products, in the profiler
FUSED_OPS = "swiftdiff_fused"  # the fused kernels' operators (swiftdiff/models/fused_kernels.cpp)


def breakdown(predictor: Predictor, samples: int, runs: int, rates: Rates) -> list[str]:
    """Where one prediction of the balance student goes, from torch's profiler: its channel-mixing
    products (two (21 K, D) x (D, D) products a layer, almost all of its arithmetic) at their
    attained rate against the square product's rate measured around them, the fused kernels' work
    between them (where the predictor runs the fused form), and everything else. Profiled times
    run a few per cent above the unprofiled ones."""
    from torch.profiler import ProfilerActivity, profile

    x_obs = torch.zeros(1, predictor.config.t_his, predictor.config.input_feats)
    for _ in range(3):
        predictor.predict(x_obs, samples, torch.Generator().manual_seed(0))

    def profiled() -> list:
        with profile(activities=[ProfilerActivity.CPU]) as profiler:
            for _ in range(runs):
                predictor.predict(x_obs, samples, torch.Generator().manual_seed(0))
        return profiler.key_averages()

    events, rate = rates.around("float32", profiled)
    seconds = {event.key: event.self_cpu_time_total / runs / 1e6 for event in events}
    total, products = sum(seconds.values()), seconds.get(CHANNEL_PRODUCT, 0.0)
    kernels = sum(spent for key, spent in seconds.items() if key.startswith(f"{FUSED_OPS}::"))
    model = predictor.model
    product_flops = len(model.blocks) * 2 * 2 * NUM_TOKENS * samples * model.latent_dim**2
    attained = product_flops / products
    return [str(samples), f"{total * 1e3:.2f}", f"{products * 1e3:.2f}", f"{attained / 1e9:.1f}",
            f"{rate / 1e9:.1f}", f"{attained / rate:.2f}", f"{kernels * 1e3:.2f}",
            f"{(total - products - kernels) * 1e3:.2f}"]  # fmt: skip


def gelu_choice(model: SwiftDiffDenoiser, samples: int, runs: int) -> list[str]:
    """The packed network's two ways of running the first channel product's GELU (fused into
    oneDNN's product, or after it: `gelu_fuses` picks one by CPU), timed interleaved so a drifting
    host slows both alike: median ms of each, and fused / after."""
    forms = {fused: torch.jit.script(PackedSwiftDiff(model, fuse_gelu=fused)) for fused in (True, False)}
    x, cond = torch.randn(2, samples, N_PRE, model.input_feats)
    t = torch.zeros(samples)
    timings: dict[bool, list[float]] = {fused: [] for fused in forms}
    with torch.inference_mode():
        for network in forms.values():
            for _ in range(3):
                network(x, t, cond)
        for _ in range(runs):
            for fused, network in forms.items():
                start = time.perf_counter()
                network(x, t, cond)
                timings[fused].append(time.perf_counter() - start)
    fused, after = (statistics.median(timings[fused]) for fused in (True, False))
    return [str(samples), f"{fused * 1e3:.2f}", f"{after * 1e3:.2f}", f"{fused / after:.3f}"]


def onnx_sessions(graph: Path) -> dict[int, object]:
    """The ONNX graph at `graph` in ONNX Runtime sessions of 1 and 2 threads."""
    import onnxruntime

    sessions = {}
    for threads in (1, 2):
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
        sessions[threads] = onnxruntime.InferenceSession(str(graph), options, providers=["CPUExecutionProvider"])
    return sessions


def joint_inputs(predictor: Predictor, joints: int, samples: int) -> dict[str, np.ndarray]:
    """One observation of `joints` positions and the noise of K samples: the ONNX graph's feeds."""
    rng = np.random.default_rng(0)
    eps_shape = (1, samples, *predictor.coefficient_shape(1)[1:])
    return {
        "history": rng.normal(0.0, 0.3, (1, predictor.config.t_his, joints, 3)).astype(np.float32),
        "eps": rng.standard_normal(eps_shape, dtype=np.float32),
        "inpaint_noise": rng.standard_normal((1, *eps_shape), dtype=np.float32),
    }


def timed_call(call: Callable[[], object], runs: int, budget_s: float) -> float:
    """Median seconds of `call`, after warm-up calls, with fewer runs where one call is slow."""
    start = time.perf_counter()
    call()
    runs = max(3, min(runs, int(budget_s / max(time.perf_counter() - start, 1e-9))))
    for _ in range(3):
        call()
    timings = []
    for _ in range(runs):
        start = time.perf_counter()
        call()
        timings.append(time.perf_counter() - start)
    return statistics.median(timings)


def timed_cuda_graph(predictor: Predictor, samples: int, runs: int, budget_s: float) -> float:
    """Median seconds of one prediction (one observation, K samples) captured once as a CUDA graph
    and replayed: the eager rows' kernel launches from Python, gone."""
    device = predictor.device
    x_obs = torch.zeros(1, predictor.config.t_his, predictor.config.input_feats, device=device)
    eps = torch.randn(1, *predictor.coefficient_shape(samples), device=device)  # (1, K, L, D)
    noise = torch.randn(predictor.sampler.num_steps, *eps.shape, device=device)
    side = torch.cuda.Stream(device)
    side.wait_stream(torch.cuda.current_stream(device))
    with torch.inference_mode(), torch.cuda.stream(side):  # warm-up off the capturing stream, as capture requires
        for _ in range(3):
            predictor.futures(x_obs, eps, noise)
    torch.cuda.current_stream(device).wait_stream(side)
    graph = torch.cuda.CUDAGraph()
    with torch.inference_mode(), torch.cuda.graph(graph):
        predictor.futures(x_obs, eps, noise)

    def replay() -> None:
        graph.replay()
        torch.cuda.synchronize(device)

    return timed_call(replay, runs, budget_s)


def joint_rows(predictor: Predictor, dataset: str, cache: Path) -> dict[str, Callable[[dict[str, np.ndarray]], object]]:
    """From joints to joints, the balance student's runtimes: `swiftdiff.load_predictor`'s
    `predict` on torch and with its automatic choice, and (where auto could export it: the onnx
    extra, the CPU) the whole one-step ONNX graph it exported, in ONNX Runtime with 1 and 2 threads."""
    on_torch = MotionPredictor(predictor, dataset, runtime="torch")
    auto = MotionPredictor(predictor, dataset, runtime="auto", onnx_cache=cache)
    exported = auto.runtime_for(1, 1) == "onnx"  # exports the graph now, not inside a timed call

    def predict(motion: MotionPredictor) -> Callable[[dict[str, np.ndarray]], object]:
        return lambda feeds: motion.predict(
            feeds["history"], samples=feeds["eps"].shape[1], eps=feeds["eps"], inpaint_noise=feeds["inpaint_noise"]
        )

    rows = {"predict, torch": predict(on_torch), "predict, auto": predict(auto)}
    for threads, session in (onnx_sessions(next(cache.glob("*.onnx"))) if exported else {}).items():
        name = f"ONNX Runtime, {threads} thread{'s' if threads > 1 else ''}"
        rows[name] = lambda feeds, session=session: session.run(None, feeds)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--smoke", action="store_true", help="tiny models and few runs: checks the script works")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, help="CPU threads (default: torch's, one per core)")
    parser.add_argument("--samples", type=int, nargs="+", default=[1, 10, 50], help="K values (default: 1 10 50)")
    parser.add_argument("--datasets", nargs="+", choices=("h36m", "amass"), default=["h36m", "amass"])
    parser.add_argument("--runs", type=int, default=30, help="timed runs per model at most (default: 30)")
    parser.add_argument("--budget", type=float, default=20.0, help="seconds of timing per model and K, about")
    parser.add_argument("--results", type=Path, default=RESULTS, help=f"file to append to (default: {RESULTS})")
    parser.add_argument(
        "--runtimes", action="store_true",
        help="the balance student only, by runtime: what `predict`'s automatic choice is measured on",
    )  # fmt: skip
    parser.add_argument(
        "--breakdown", action="store_true",
        help="the packed balance student only, profiled: its channel products' rate and the time of everything else",
    )  # fmt: skip
    parser.add_argument("--no-record", action="store_true", help="print only")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    runs = 2 if args.smoke else args.runs
    budget = 0.5 if args.smoke else args.budget
    size = 256 if args.smoke else 1024
    rates = Rates(device, size)
    for name in PRECISIONS:
        rates.now(name)
    print(f"{describe(device)}; device {device}; matmul {rates.summary()}", flush=True)

    if args.breakdown:
        return record_breakdown(args, device, rates, runs)
    header = ["dataset", "model", "K", "time (ms)", "teacher / time", "floor (ms)", "time / floor"]
    rows, measured = [], {}
    folder = tempfile.TemporaryDirectory()
    for dataset in args.datasets:
        config, teacher_steps, models = cases(dataset, args.smoke, device)
        balance = models[4]
        balance_predictor = build(balance, config, teacher_steps, device)
        folder_path = Path(folder.name) / dataset
        joints = max(layout.num_joints for layout in LAYOUTS[dataset])
        by_joints = joint_rows(balance_predictor, dataset, folder_path / "cache")
        timed_models = [balance] if args.runtimes else models
        for samples in args.samples:
            names = [case.name for case in timed_models]
            operations = {}
            for case in timed_models:
                predictor = build(case, config, teacher_steps, device)
                (seconds, used), rate = rates.around(case.precision, partial(timed, predictor, samples, runs, budget))
                operations[case.name] = flops(predictor, samples)
                floor = operations[case.name] / rate
                measured[dataset, case.name, samples] = (seconds, floor)
                print(f"{dataset} {case.name} K={samples}: {seconds * 1e3:.2f} ms ({used} runs)", flush=True)
                if device.type == "cuda" and case.num_steps == 1 and case.final:
                    name = f"{case.name}, CUDA graph"
                    try:
                        graphed = timed_cuda_graph(predictor, samples, runs, budget)
                    except RuntimeError as error:  # a model whose forward cannot be captured: say why
                        print(f"{dataset} {name} K={samples}: not captured ({str(error).splitlines()[0]})")
                    else:
                        measured[dataset, name, samples] = (graphed, floor)
                        names.append(name)
                        print(f"{dataset} {name} K={samples}: {graphed * 1e3:.2f} ms", flush=True)
            feeds = joint_inputs(balance_predictor, joints, samples)
            for runtime, call in by_joints.items():
                name = f"{balance.name}, {runtime}"
                seconds, rate = rates.around("float32", partial(timed_call, partial(call, feeds), runs, budget))
                measured[dataset, name, samples] = (seconds, operations[balance.name] / rate)
                names.append(name)
                print(f"{dataset} {name} K={samples}: {seconds * 1e3:.2f} ms", flush=True)
            teacher = None if args.runtimes else measured[dataset, models[1].name, samples][0]
            for name in names:
                seconds, floor = measured[dataset, name, samples]
                speedup = "-" if teacher is None else f"{teacher / seconds:.2f}x"
                rows.append([dataset, name, str(samples), f"{seconds * 1e3:.2f}", speedup,
                             f"{floor * 1e3:.3f}", f"{seconds / floor:.2f}"])  # fmt: skip
    folder.cleanup()
    table = markdown_table(header, rows)
    judged = "h36m" in args.datasets and not args.runtimes
    verdicts = targets(measured, args.samples, cases("h36m", args.smoke, device)[2]) if judged else []
    print("\n" + table + "\n" + "\n".join(verdicts))
    if not args.no_record:
        title = ("Runtimes" if args.runtimes else "Latency") + (" (smoke)" if args.smoke else "") + f", {device.type}"
        notes = f"Matrix-multiply rate, measured around each row (its floor is in its precision): {rates.summary()}.\n"
        notes += "\n".join(f"- {v}" for v in verdicts)
        append_results(title, table, notes, args.results)
    return 0


def record_breakdown(args: argparse.Namespace, device: torch.device, rates: Rates, runs: int) -> int:
    header = ["dataset", "K", "prediction (ms)", "channel products (ms)", "their GFLOP/s", "square GFLOP/s",
              "products / square", "fused kernels (ms)", "everything else (ms)"]  # fmt: skip
    gelu_header = ["dataset", "K", "GELU fused (ms)", "GELU after (ms)", "fused / after"]
    rows, gelu_rows = [], []
    for dataset in args.datasets:
        config, teacher_steps, models = cases(dataset, args.smoke, device)
        predictor = build(models[4], config, teacher_steps, device)
        for samples in args.samples:
            rows.append([dataset, *breakdown(predictor, samples, runs, rates)])
            gelu_rows.append([dataset, *gelu_choice(predictor.model, samples, max(runs, 600 // samples))])
            print(" ".join(rows[-1]), "|", " ".join(gelu_rows[-1]), flush=True)
    table = markdown_table(header, rows) + "\n\n" + markdown_table(gelu_header, gelu_rows)
    print("\n" + table)
    if not args.no_record:
        smoke = " (smoke)" if args.smoke else ""
        form = "the fused form" if load_fused_kernels() else f"the packed form ({why_not_fused()})"
        notes = (f"Profiled over {runs} predictions per K, {form}. The second table times the packed network "
                 f"alone, both forms interleaved; this CPU runs the GELU {'fused' if gelu_fuses() else 'after'}.")
        append_results(f"Where the balance student's time goes{smoke}, {device.type}", table, notes,
                       args.results)  # fmt: skip
    return 0


def targets(measured: dict, samples: list[int], models: list[Case]) -> list[str]:
    """The issue's targets at H36M sizes, each with what was measured, for the balance student in
    float32 and (where it was timed) bfloat16."""
    teacher, balance = models[1].name, models[4].name
    contenders = [balance] + [case.name for case in models if case.precision == "bfloat16"]
    out = []

    def verdict(ok: bool) -> str:
        return "met" if ok else "MISSED"

    if 10 in samples:
        for name in contenders:
            seconds = measured["h36m", name, 10][0]
            out.append(f"{name} at K=10: {seconds * 1e3:.1f} ms, target {TARGET_REALTIME_S * 1e3:.0f} ms: "
                       f"{verdict(seconds <= TARGET_REALTIME_S)}")  # fmt: skip
    if 1 in samples:
        float32_floor = measured["h36m", balance, 1][1]
        for name in contenders:
            seconds, floor = measured["h36m", name, 1]
            out.append(f"{name} at K=1: {seconds / float32_floor:.2f}x the float32 floor ({seconds / floor:.2f}x "
                       f"its own), target {TARGET_FLOOR_FACTOR:.0f}x the float32 floor: "
                       f"{verdict(seconds <= TARGET_FLOOR_FACTOR * float32_floor)}")  # fmt: skip
    if 50 in samples:
        for name in contenders:
            speedup = measured["h36m", teacher, 50][0] / measured["h36m", name, 50][0]
            out.append(f"{name} at K=50: {speedup:.1f}x faster than the {teacher.lower()}, target "
                       f"{TARGET_SPEEDUP:.0f}x: {verdict(speedup >= TARGET_SPEEDUP)}")  # fmt: skip
    return out


if __name__ == "__main__":
    sys.exit(main())
