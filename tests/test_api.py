"""swiftdiff.load_predictor and `swiftdiff-study predict`: positions in, futures out, on the bundled
tiny teachers and on small students of both datasets."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import swiftdiff
from swiftdiff.api import MotionPredictor
from swiftdiff.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from swiftdiff.cli import main
from swiftdiff.data import load_dataset
from swiftdiff.data.h36m import H36M_FILE, read_h36m_file
from swiftdiff.data.importer import ImportSettings, import_mocap
from swiftdiff.data.layouts import H36M_FILE_LAYOUT
from swiftdiff.data.npz import read_npz
from swiftdiff.data.skeleton import H36M_KEPT_JOINTS
from swiftdiff.errors import SwiftDiffError
from swiftdiff.export.graph import write_onnx_graph
from swiftdiff.models import SwiftDiffConfig, SwiftDiffDenoiser
from swiftdiff.models.packed import packing_available
from swiftdiff.prediction import Predictor, outputs_on_pairs
from swiftdiff.teachers.entry import BUNDLED_TEACHERS

ONE_STEP = next(BUNDLED_TEACHERS.glob("*/one_step.pt"))
S_STEP = next(BUNDLED_TEACHERS.glob("*.pt"))


@pytest.fixture(scope="module")
def sequence(synthetic_h36m) -> np.ndarray:
    """A test subject's sequence of the default synthetic dataset, DLow's 32 joints, world frame."""
    content = read_h36m_file(synthetic_h36m / H36M_FILE)
    return next(iter(content["S9"].values()))


@pytest.fixture(scope="module")
def one_step():
    return swiftdiff.load_predictor(ONE_STEP)


def student_checkpoint(tmp_path, dataset: str, feats: int):
    torch.manual_seed(0)
    model = SwiftDiffDenoiser(input_feats=feats, num_layers=1, latent_dim=16)
    torch.nn.init.normal_(model.out.weight, std=0.1)
    config = SwiftDiffConfig(input_feats=feats, num_layers=1, latent_dim=16)
    return save_checkpoint(tmp_path / f"{dataset}.pt", Checkpoint("student", config, dataset, 20, model.state_dict()))


def test_what_a_predictor_says_about_itself(one_step):
    assert (one_step.t_his, one_step.t_pred, one_step.fps, one_step.joints) == (25, 100, 50, (32, 17))
    assert one_step.sampling_steps == 1 and one_step.noise_shapes(2, 3) == ((2, 3, 20, 48), (1, 2, 3, 20, 48))
    teacher = swiftdiff.load_predictor(S_STEP)
    assert teacher.sampling_steps == 20 and teacher.noise_shapes(1, 1)[1] == (20, 1, 1, 20, 48)


def test_futures_are_the_models_root_relative_output_placed_at_the_last_root(one_step, sequence):
    history = sequence[100:125]  # (25, 32, 3)
    eps_shape, noise_shape = one_step.noise_shapes(1, 4)
    generator = torch.Generator().manual_seed(3)
    eps, noise = torch.randn(eps_shape, generator=generator), torch.randn(noise_shape, generator=generator)
    futures = one_step.predict(history, samples=4, eps=eps[0].numpy(), inpaint_noise=noise[:, 0].numpy())
    assert futures.shape == (4, 100, 32, 3)
    # By hand: the loader's features of the 17 kept joints, the network through the internal path.
    kept = history[:, list(H36M_KEPT_JOINTS)]
    features = torch.from_numpy((kept[:, 1:] - kept[:, :1]).reshape(1, 25, 48))
    relative = one_step._predictor.futures(features, eps, noise)
    root = history[-1, 0]
    expected = relative.numpy().reshape(4, 100, 16, 3) + root
    np.testing.assert_allclose(futures[:, :, list(H36M_KEPT_JOINTS[1:])], expected, atol=1e-5)
    np.testing.assert_allclose(futures[:, :, 0], np.broadcast_to(root, (4, 100, 3)), atol=1e-6)
    # DLow's dropped joints keep their last offset from their anchor: the synthetic data writes
    # the hand sites 20-23 at the left wrist (19), so they stay on it.
    for joint in (20, 21, 22, 23):
        np.testing.assert_allclose(futures[:, :, joint], futures[:, :, 19], atol=1e-6)
    offset = history[-1, 4] - history[-1, 3]
    np.testing.assert_allclose(futures[:, :, 4] - futures[:, :, 3], np.broadcast_to(offset, (4, 100, 3)), atol=1e-5)
    # The 17 kept joints alone give the same futures for them.
    kept_only = one_step.predict(kept, samples=4, eps=eps[0].numpy(), inpaint_noise=noise[:, 0].numpy())
    np.testing.assert_allclose(kept_only, futures[:, :, list(H36M_KEPT_JOINTS)], atol=1e-6)


def test_the_future_is_a_plausible_continuation(one_step, synthetic_h36m):
    """On every third test window, the best of 50 futures is as much closer to the truth than holding the
    last pose as `evaluate` measures on all of them (ADE-B 0.423 against 0.526 m)."""
    data = load_dataset("h36m", synthetic_h36m)
    windows = data.windows("test")[::3]  # (W, 125, 48), root-relative
    root = np.zeros((*windows.shape[:2], 1, 3), dtype=np.float32)
    history = np.concatenate([root, windows.reshape(*windows.shape[:2], 16, 3)], axis=2)  # (W, 125, 17, 3)
    futures = one_step.predict(history[:, :25], samples=50, seed=0)  # (W, 50, 100, 17, 3)
    truth = history[:, None, 25:]
    best = np.linalg.norm((futures - truth).reshape(*futures.shape[:3], -1), axis=-1).mean(-1).min(1).mean()
    still = np.linalg.norm((history[:, None, 24:25] - truth).reshape(len(windows), 1, 100, -1), axis=-1).mean()
    assert best < 0.85 * still


def test_noise_makes_it_reproducible_and_seeds_repeatable(one_step, sequence):
    history = np.stack([sequence[0:25], sequence[50:75]])  # (2, 25, 32, 3)
    first, again = one_step.predict(history, samples=3, seed=1), one_step.predict(history, samples=3, seed=1)
    assert first.shape == (2, 3, 100, 32, 3) and np.array_equal(first, again)
    assert not np.allclose(first, one_step.predict(history, samples=3, seed=2))
    assert not np.allclose(first, one_step.predict(history, samples=3))  # no seed: fresh noise
    eps = np.random.default_rng(0).normal(size=one_step.noise_shapes(2, 3)[0]).astype(np.float32)
    # With eps given, the inpainting noise still comes from the seed.
    with_eps = one_step.predict(history, 3, seed=5, eps=eps)
    assert not np.array_equal(with_eps, one_step.predict(history, 3, seed=9, eps=eps))
    noise = np.zeros(one_step.noise_shapes(2, 3)[1], dtype=np.float32)
    fixed = one_step.predict(history, 3, seed=5, eps=eps, inpaint_noise=noise)
    assert np.array_equal(fixed, one_step.predict(history, 3, seed=9, eps=eps, inpaint_noise=noise))
    # K comes from eps where samples is not given: 3 futures of each history, the same ones
    assert np.array_equal(fixed, one_step.predict(history, seed=9, eps=eps, inpaint_noise=noise))
    assert one_step.predict(history[0], eps=eps[0], seed=1).shape == (3, 100, 32, 3)
    assert one_step.predict(history[0], seed=1).shape == (1, 100, 32, 3)  # neither: one future


def test_an_amass_student_keeps_the_belfusion_layout(tmp_path):
    predictor = swiftdiff.load_predictor(student_checkpoint(tmp_path, "amass", 63))
    assert (predictor.t_his, predictor.t_pred, predictor.fps, predictor.joints) == (30, 120, 60, (22,))
    rng = np.random.default_rng(0)
    history = rng.normal(size=(30, 22, 3)).astype(np.float32)  # joint 0 the root trajectory, the rest relative
    eps_shape, noise_shape = predictor.noise_shapes(1, 2)
    eps, noise = rng.normal(size=eps_shape[1:]).astype(np.float32), rng.normal(size=(1, 2, 20, 63)).astype(np.float32)
    futures = predictor.predict(history, samples=2, eps=eps, inpaint_noise=noise)
    features = torch.from_numpy(history[None, :, 1:].reshape(1, 30, 63))
    relative = predictor._predictor.futures(features, torch.from_numpy(eps[None]), torch.from_numpy(noise[:, None]))
    np.testing.assert_allclose(futures[:, :, 1:], relative.numpy().reshape(2, 120, 21, 3), atol=1e-5)
    np.testing.assert_allclose(futures[:, :, 0], np.broadcast_to(history[-1, 0], (2, 120, 3)), atol=1e-6)
    assert noise_shape == (1, 1, 2, 20, 63)


@pytest.mark.parametrize(
    ("history", "arguments", "message"),
    [
        (np.zeros((25, 32)), {}, "history must be (t_his, J, 3) or (B, t_his, J, 3) with t_his = 25"),
        (np.zeros((24, 32, 3)), {}, "with t_his = 25, got shape (24, 32, 3)"),
        (np.zeros((25, 22, 3)), {}, "history has 22 joints; a h36m model takes 32 or 17"),
        (np.full((25, 17, 3), np.nan), {}, "NaN or infinite"),
        (np.zeros((25, 17, 3)), {"samples": 0}, "samples must be a whole number of at least 1, got 0"),
        (np.zeros((25, 17, 3)), {"samples": 2.5}, "samples must be a whole number of at least 1, got 2.5"),
        (np.zeros((25, 17, 3)), {"samples": True}, "got True"),
        (np.zeros((25, 17, 3)), {"samples": 2, "eps": np.zeros((3, 20, 48))}, "eps must have shape (2, 20, 48)"),
        (np.zeros((2, 25, 17, 3)), {"inpaint_noise": np.zeros((1, 1, 20, 48))}, "inpaint_noise must have shape"),
    ],
)
def test_bad_input_is_one_line(one_step, history, arguments, message):
    with pytest.raises(SwiftDiffError) as caught:
        one_step.predict(history, **arguments)
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_predict_on_the_command_line(one_step, sequence, tmp_path, capsys):
    clip = tmp_path / "clip.npy"
    np.save(clip, sequence[:40])  # more frames than the history: the last 25 are used
    out = tmp_path / "futures.npz"
    args = ["predict", "--checkpoint", str(ONE_STEP), "--input", str(clip), "--samples", "3", "--seed", "4"]
    assert main([*args, "--out", str(out)]) == 0 and "futures (3, 100, 32, 3)" in capsys.readouterr().out
    with np.load(out) as written:
        assert written["futures"].shape == (3, 100, 32, 3) and int(written["t_pred"]) == 100
        assert str(written["dataset"]) == "h36m" and int(written["seed"]) == 4
        np.testing.assert_array_equal(written["history"], sequence[15:40])
        np.testing.assert_array_equal(written["futures"], one_step.predict(sequence[15:40], samples=3, seed=4))
    assert [path.name for path in tmp_path.iterdir() if path.name.startswith(".")] == []


def test_predict_from_a_bvh_clip_is_predicting_from_its_import(one_step, cmu_clips, tmp_path, capsys):
    """A .bvh input is converted as `data import` converts it, at the model's rate, and its last
    t_his frames are the history."""
    for subject in ("a", "b"):  # the same clip twice: the import's shared scale is this clip's own
        (tmp_path / "src" / subject).mkdir(parents=True)
        (tmp_path / "src" / subject / "walk.bvh").write_bytes((cmu_clips / "12_01.bvh").read_bytes())
    # as `data import` converts (which would refuse these clips: too short to hold out validation)
    import_mocap(tmp_path / "src", tmp_path / "data", ImportSettings("h36m"), progress=False)
    imported = read_npz(tmp_path / "data" / "data_3d_h36m.npz", "positions_3d")["a"]["walk"]
    out = tmp_path / "futures.npz"
    args = ["predict", "--checkpoint", str(ONE_STEP), "--input", str(tmp_path / "src" / "a" / "walk.bvh")]
    assert main([*args, "--samples", "2", "--seed", "3", "--out", str(out)]) == 0
    assert "futures (2, 100, 32, 3)" in capsys.readouterr().out
    with np.load(out) as written:
        np.testing.assert_array_equal(written["history"], imported[-25:])
        np.testing.assert_array_equal(written["futures"], one_step.predict(imported[-25:], samples=2, seed=3))


@pytest.mark.parametrize(
    ("make_input", "out_name", "message"),
    [
        (lambda folder: folder / "missing.npy", "f.npz", "input not found"),
        (lambda folder: _write(folder / "clip.bvh", b"HIERARCHY\n"), "f.npz", "the HIERARCHY is incomplete"),
        (lambda folder: _write(folder / "text.npy", b"not an array"), "f.npz", "not a readable .npy or .npz"),
        (lambda folder: _save(folder / "short.npy", np.zeros((10, 32, 3))), "f.npz", "T >= 25 frames"),
        (lambda folder: _save(folder / "ok.npy", np.zeros((25, 32, 3))), "f.txt", "--out must be a .npz"),
        (lambda folder: folder, "f.npz", "is a folder: give a .npy, .npz or .bvh file"),
        (lambda folder: _pickled(folder / "objects.npy"), "f.npz", "pickled Python objects, which are never read"),
        (lambda folder: _save(folder / "ok.npy", np.zeros((25, 32, 3))), "no-such-folder/f.npz", "does not exist"),
    ],
)
def test_predict_refuses_bad_input_in_one_line(tmp_path, capsys, make_input, out_name, message):
    source = make_input(tmp_path)
    code = main(["predict", "--checkpoint", str(ONE_STEP), "--input", str(source), "--out", str(tmp_path / out_name)])
    error = capsys.readouterr().err.strip()
    assert code == 2 and len(error.splitlines()) == 1 and message in error, error
    assert not (tmp_path / out_name).exists()


def test_predict_refuses_a_unit_it_does_not_know_whatever_the_input(tmp_path, capsys):
    source = _save(tmp_path / "ok.npy", np.zeros((25, 32, 3)))
    code = main(["predict", "--checkpoint", str(ONE_STEP), "--input", str(source), "--units", "furlong",
                 "--out", str(tmp_path / "f.npz")])  # fmt: skip
    error = capsys.readouterr().err.strip()
    assert code == 2 and "--units 'furlong'" in error and not (tmp_path / "f.npz").exists(), error


def _pickled(path):
    np.save(path, np.array([{"joints": 32}], dtype=object), allow_pickle=True)
    return path


def _write(path, content: bytes):
    path.write_bytes(content)
    return path


def _save(path, array):
    np.save(path, array)
    return path


def test_the_onnx_graph_predicts_what_the_python_api_does(one_step, sequence, tmp_path, capsys):
    """One graph from joints to joints, B and K dynamic: ONNX Runtime on other B and K than the
    traced example, with the same noise, gives the Python API's futures within 1e-4 m."""
    import onnxruntime

    out = tmp_path / "one_step.onnx"
    assert main(["export", "--checkpoint", str(ONE_STEP), "--out", str(out)]) == 0
    assert "ONNX opset 20" in capsys.readouterr().out
    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["history", "eps", "inpaint_noise"]
    history = np.stack([sequence[i : i + 25] for i in (0, 60, 120, 180, 240)]).astype(np.float32)  # B = 5
    eps_shape, noise_shape = one_step.noise_shapes(5, 7)  # K = 7
    rng = np.random.default_rng(1)
    eps, noise = rng.normal(size=eps_shape).astype(np.float32), rng.normal(size=noise_shape).astype(np.float32)
    (futures,) = session.run(None, {"history": history, "eps": eps, "inpaint_noise": noise})
    expected = one_step.predict(history, samples=7, eps=eps, inpaint_noise=noise)
    assert futures.shape == (5, 7, 100, 32, 3) and np.abs(futures - expected).max() < 1e-4


def test_onnx_export_refuses_what_it_cannot_export(tmp_path, capsys):
    cases = [
        (["--checkpoint", str(S_STEP), "--out", str(tmp_path / "t.onnx")], "one-step models"),
        (["--checkpoint", str(ONE_STEP), "--out", str(tmp_path / "t.pt")], "give an --out ending in .onnx"),
        (["--checkpoint", str(ONE_STEP), "--joints", "22", "--out", str(tmp_path / "t.onnx")], "no 22-joint layout"),
    ]
    for arguments, message in cases:
        code = main(["export", *arguments])
        error = capsys.readouterr().err.strip()
        assert code == 2 and len(error.splitlines()) == 1 and message in error, error
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def exported_graph(own_cache_folder) -> Path:
    """The tiny one-step teacher's graph, exported where auto keeps it by default (once a process)."""
    swiftdiff.load_predictor(ONE_STEP).runtime_for(1, 1)
    (graph,) = (own_cache_folder / "swiftdiff" / "onnx").glob("*-32j-*.onnx")
    return graph


def test_auto_predicts_small_calls_in_onnx_runtime_and_the_rest_with_torch(exported_graph, sequence, tmp_path, capsys):
    """On the CPU in float32, B x K <= 2 runs the exported graph (kept in the cache and reused by
    the next load); it predicts the torch path's futures within 1e-4 m."""
    empty = tmp_path / "onnx"
    assert swiftdiff.load_predictor(ONE_STEP, onnx_cache=empty).runtime_for(2, 5) == "torch" and not empty.exists()
    written = exported_graph.stat().st_mtime_ns
    auto = swiftdiff.load_predictor(ONE_STEP)
    history = sequence[:25]
    futures = auto.predict(history, samples=2, seed=1)
    assert exported_graph.stat().st_mtime_ns == written  # reused, not exported again
    assert auto.runtime_for(1, 2) == "onnx" and auto.runtime_for(2, 1) == "onnx" and auto.runtime_for(1, 3) == "torch"
    on_torch = swiftdiff.load_predictor(ONE_STEP, runtime="torch")
    assert on_torch.runtime_for(1, 1) == "torch"
    assert 0 < np.abs(futures - on_torch.predict(history, samples=2, seed=1)).max() < 1e-4  # two runtimes

    out = tmp_path / "futures.npz"
    clip = tmp_path / "clip.npy"
    np.save(clip, history)
    args = ["predict", "--checkpoint", str(ONE_STEP), "--input", str(clip), "--samples", "1", "--out", str(out)]
    for runtime in ("onnx", "torch"):
        assert main([*args, "--runtime", runtime]) == 0 and f", {runtime})" in capsys.readouterr().out
        with np.load(out) as saved:
            assert str(saved["runtime"]) == runtime


def test_auto_stays_on_torch_where_onnx_runtime_cannot_serve(tmp_path):
    """A bfloat16 or S-step model is not exported; forcing ONNX there is one line."""
    assert swiftdiff.load_predictor(S_STEP, onnx_cache=tmp_path).runtime_for(1, 1) == "torch"
    with pytest.raises(SwiftDiffError, match="for one-step models; this one takes 20 steps"):
        swiftdiff.load_predictor(S_STEP, runtime="onnx")
    if packing_available("bfloat16"):
        student = student_checkpoint(tmp_path / "student", "h36m", 48)
        in_bfloat16 = swiftdiff.load_predictor(student, precision="bfloat16", onnx_cache=tmp_path / "onnx")
        assert in_bfloat16.runtime_for(1, 1) == "torch"
    with pytest.raises(SwiftDiffError, match="runtime must be one of auto, torch, onnx"):
        swiftdiff.load_predictor(ONE_STEP, runtime="tensorrt")
    assert not (tmp_path / "onnx").exists()


def test_a_graph_that_disagrees_with_torch_is_not_used(exported_graph, sequence, tmp_path):
    """The cached graph with one weight moved: its futures are far from the torch path's, so auto
    warns and predicts with torch, and a forced ONNX runtime refuses."""
    import onnx

    graph = onnx.load(exported_graph)
    weight = max(graph.graph.initializer, key=lambda tensor: np.prod(tensor.dims))
    values = onnx.numpy_helper.to_array(weight) + 0.05
    weight.CopyFrom(onnx.numpy_helper.from_array(values.astype(np.float32), weight.name))
    cache = tmp_path / "onnx"
    cache.mkdir()
    onnx.save(graph, cache / exported_graph.name)
    auto = swiftdiff.load_predictor(ONE_STEP, onnx_cache=cache)
    with pytest.warns(RuntimeWarning, match="m from the torch path's"):
        assert auto.runtime_for(1, 1) == "torch"
    on_torch = swiftdiff.load_predictor(ONE_STEP, runtime="torch")
    history = sequence[:25]
    np.testing.assert_array_equal(auto.predict(history, seed=2), on_torch.predict(history, seed=2))
    forced = swiftdiff.load_predictor(ONE_STEP, onnx_cache=cache, runtime="onnx")
    with pytest.raises(SwiftDiffError, match="m from the torch path's"):
        forced.predict(history, seed=2)


@pytest.mark.slow  # exports graphs
def test_a_cache_that_cannot_be_written_or_is_damaged_still_predicts(exported_graph, tmp_path, capsys):
    blocked = tmp_path / "a file"
    blocked.write_text("not a folder")
    auto = swiftdiff.load_predictor(ONE_STEP, onnx_cache=blocked / "onnx")
    assert auto.runtime_for(1, 1) == "onnx" and blocked.read_text() == "not a folder"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["a file"]
    cache = tmp_path / "onnx"
    cache.mkdir()
    graph = cache / exported_graph.name
    shutil.copyfile(exported_graph, graph)
    capsys.readouterr()
    swiftdiff.load_predictor(ONE_STEP, onnx_cache=cache).runtime_for(1, 1)
    assert capsys.readouterr().err == ""  # found in the cache: nothing to say
    graph.write_bytes(graph.read_bytes()[:1000])  # truncated: exported again, saying what the wait is
    assert swiftdiff.load_predictor(ONE_STEP, onnx_cache=cache).runtime_for(1, 1) == "onnx"
    (notice,) = capsys.readouterr().err.splitlines()
    assert notice == f"notice: building this model's ONNX graph for 32 joints, once (tens of seconds; kept in {cache})"
    assert graph.stat().st_size > 1000 and list(cache.iterdir()) == [graph]


def test_every_way_of_predicting_takes_the_one_shared_step(sequence, tmp_path, monkeypatch):
    """A deliberate change to `Predictor.outputs` (the sampler's result shifted) reaches every path:
    `Predictor.predict` (evaluate, Acc), `outputs_on_pairs` (F of eq. 10-11), the API on torch and
    the ONNX graph exported from it."""
    import onnxruntime

    predictor = Predictor.from_checkpoint(load_checkpoint(ONE_STEP), torch.device("cpu"))
    api = MotionPredictor(predictor, "h36m", runtime="torch")
    history = sequence[:25][None].astype(np.float32)  # (1, 25, 32, 3)
    features = torch.from_numpy(H36M_FILE_LAYOUT.features(history))  # (1, 25, 48)
    eps_shape, noise_shape = api.noise_shapes(1, 2)
    rng = np.random.default_rng(0)
    eps, noise = rng.normal(size=eps_shape).astype(np.float32), rng.normal(size=noise_shape).astype(np.float32)

    def every_path(name: str) -> list[np.ndarray]:
        graph = onnxruntime.InferenceSession(
            str(write_onnx_graph(predictor, H36M_FILE_LAYOUT, tmp_path / f"{name}.onnx")),
            providers=["CPUExecutionProvider"],
        )
        pairs = outputs_on_pairs(predictor, features.expand(2, -1, -1), torch.from_numpy(eps[0]),
                                 torch.from_numpy(noise[:, 0]))  # fmt: skip
        return [
            predictor.predict(features, 2, torch.Generator().manual_seed(0)).numpy(), pairs.numpy(),
            api.predict(history, 2, eps=eps, inpaint_noise=noise),
            graph.run(None, {"history": history, "eps": eps, "inpaint_noise": noise})[0],
        ]  # fmt: skip

    before = every_path("before")
    np.testing.assert_allclose(before[3], before[2], atol=1e-4)
    shared = Predictor.outputs
    monkeypatch.setattr(Predictor, "outputs", lambda self, *args: shared(self, *args) + 0.5)
    after = every_path("after")
    for name, old, new in zip(("predict", "outputs_on_pairs", "the API", "ONNX"), before, after, strict=True):
        assert np.abs(new - old).max() > 0.05, f"{name} does not take Predictor.outputs"
