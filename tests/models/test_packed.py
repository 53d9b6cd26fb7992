"""The packed inference form of SwiftDiff's MLP computes the module's function: within float
rounding in float32, within 1e-2 of the output's size in bfloat16 (and closer than the whole
network run in bfloat16); the predictor uses it exactly where it should."""

import copy

import pytest
import torch

from swiftdiff.data import H36M_CONFIG
from swiftdiff.errors import SwiftDiffError
from swiftdiff.models import SwiftDiffDenoiser, TransFusionDenoiser
from swiftdiff.models.packed import PackedSwiftDiff, gelu_fuses, packing_available
from swiftdiff.prediction import Predictor, check_precision

pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")
needs_packing = pytest.mark.skipif(not packing_available("float32"), reason="this torch build has no oneDNN")
needs_bfloat16 = pytest.mark.skipif(not packing_available("bfloat16"), reason="no bfloat16 products on this CPU")


def trained_like(layers: int, dim: int) -> SwiftDiffDenoiser:
    """Default initialisation with the zero-initialised parts moved off zero, as training leaves them."""
    torch.manual_seed(0)
    model = SwiftDiffDenoiser(input_feats=48, num_layers=layers, latent_dim=dim).eval()
    with torch.no_grad():
        model.out.weight.normal_(0.0, 0.02)
        model.out.bias.normal_(0.0, 0.02)
        for block in model.blocks:
            block.LN1.weight.uniform_(0.5, 1.5)
            block.LN2.bias.normal_(0.0, 0.1)
    return model


def inputs(batch: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(1)
    x, cond = torch.randn(2, batch, 20, 48, generator=generator)
    return x, torch.zeros(batch), cond


def relative_error(output: torch.Tensor, reference: torch.Tensor) -> float:
    return ((output.double() - reference).norm() / reference.norm()).item()


@torch.inference_mode()
def reference(model: SwiftDiffDenoiser, x, t, cond) -> torch.Tensor:
    return copy.deepcopy(model).double()(x.double(), t, cond.double())


@needs_packing
@pytest.mark.parametrize(("layers", "dim", "batch"), [(2, 32, 1), (3, 128, 7), (10, 768, 10)])
@pytest.mark.parametrize("fuse_gelu", [True, False], ids=["gelu-fused", "gelu-after"])
def test_float32_packing_equals_the_module(layers, dim, batch, fuse_gelu):
    """Both ways of running the first channel product's GELU (the CPU picks one, `gelu_fuses`)."""
    assert_equals_the_module(lambda model: PackedSwiftDiff(model, fuse_gelu=fuse_gelu), layers, dim, batch)


def assert_equals_the_module(inference_form, layers: int, dim: int, batch: int) -> None:
    """`inference_form(model)` within 4x the module's own float32 error of the float64 module, and
    its scripted form equal to it over three calls (the profiling run, then the optimised graph)."""
    model = trained_like(layers, dim)
    x, t, cond = inputs(batch)
    expected = reference(model, x, t, cond)
    with torch.inference_mode():
        module_error = relative_error(model(x, t, cond), expected)
        network = inference_form(model)
        assert network(x, t, cond).shape == (batch, 20, 48)
        assert relative_error(network(x, t, cond), expected) < max(4 * module_error, 1e-6)
        scripted = torch.jit.script(network)
        for _ in range(3):
            assert torch.equal(scripted(x, t, cond), network(x, t, cond))


@pytest.mark.parametrize(("capability", "fuses"), [("AVX512", True), ("AVX2", False), ("DEFAULT", False)])
def test_the_gelu_is_fused_only_on_avx512_cpus(monkeypatch, capability, fuses):
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    assert gelu_fuses() is fuses
    assert all(block.fuse_gelu is fuses for block in PackedSwiftDiff(trained_like(2, 32)).blocks)


@needs_bfloat16
@pytest.mark.parametrize(("layers", "dim"), [(2, 32), (10, 768)])
def test_bfloat16_products_keep_most_of_float32s_accuracy(layers, dim):
    model = trained_like(layers, dim)
    x, t, cond = inputs(10)
    expected = reference(model, x, t, cond)
    with torch.inference_mode():
        packed_error = relative_error(PackedSwiftDiff(model, precision="bfloat16")(x, t, cond), expected)
        whole_network = copy.deepcopy(model).to(torch.bfloat16)(x.bfloat16(), t, cond.bfloat16())
    assert 1e-5 < packed_error < 5e-3  # it does run in bfloat16, and stays close
    assert packed_error < relative_error(whole_network, expected) / 2


@needs_packing
def test_packing_copies_the_weights_it_was_built_from():
    model = trained_like(2, 32)
    x, t, cond = inputs(3)
    with torch.inference_mode():
        packed = PackedSwiftDiff(model)
        before = packed(x, t, cond)
        for parameter in model.parameters():
            parameter.add_(1.0)
        assert torch.equal(packed(x, t, cond), before)


def test_unknown_precision_is_refused():
    with pytest.raises(ValueError, match="unknown precision 'float16'"):
        PackedSwiftDiff(trained_like(1, 32), precision="float16")
    with pytest.raises(SwiftDiffError, match="unknown precision 'half'"):
        Predictor.for_model(trained_like(1, 32), H36M_CONFIG, num_steps=1, teacher_steps=20,
                            device=torch.device("cpu"), precision="half")  # fmt: skip


def small_teacher() -> TransFusionDenoiser:
    torch.manual_seed(0)
    model = TransFusionDenoiser(input_feats=48, num_frames=20, latent_dim=32, num_layers=1, num_heads=2, ff_size=64)
    with torch.no_grad():
        for parameter in model.parameters():  # the zero-initialised output layer would make every output 0
            parameter.normal_(0.0, 0.02)
    return model


def futures(predictor: Predictor) -> torch.Tensor:
    x_obs = torch.randn(2, H36M_CONFIG.t_his, H36M_CONFIG.input_feats, generator=torch.Generator().manual_seed(2))
    return predictor.predict(x_obs, 5, torch.Generator().manual_seed(3))


def predictor_pair(model: torch.nn.Module, precision: str = "float32") -> tuple[Predictor, Predictor]:
    final = Predictor.for_model(model, H36M_CONFIG, num_steps=1, teacher_steps=20, device=torch.device("cpu"),
                                precision=precision)  # fmt: skip
    return final, Predictor(final.model, final.sampler, final.config)


@needs_packing
def test_a_final_predictor_runs_the_scripted_packed_student_and_predicts_the_same():
    final, training = predictor_pair(trained_like(3, 64))
    fast, plain = futures(final), futures(training)
    assert isinstance(final._network, torch.jit.ScriptModule)
    assert training._network is training.model
    torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-5)


def test_a_final_teacher_runs_a_frozen_trace_and_predicts_the_same():
    model = small_teacher()
    final, training = predictor_pair(model.eval())
    torch.testing.assert_close(futures(final), futures(training), rtol=1e-5, atol=1e-5)
    assert isinstance(final._network, torch.jit.ScriptModule)


@needs_bfloat16
def test_bfloat16_predictions_stay_close_to_float32s():
    student, student_float32 = predictor_pair(trained_like(3, 64), precision="bfloat16")
    assert 1e-7 < relative_error(futures(student), futures(student_float32).double()) < 5e-3


def test_bfloat16_is_refused_where_no_packed_student_runs():
    with pytest.raises(SwiftDiffError, match="bfloat16 runs SwiftDiff students only, not a TransFusionDenoiser"):
        predictor_pair(small_teacher(), precision="bfloat16")
    with pytest.raises(SwiftDiffError, match="device cuda:0 cannot run it"):
        check_precision("bfloat16", torch.device("cuda:0"))
    check_precision("float32", torch.device("cuda:0"))
