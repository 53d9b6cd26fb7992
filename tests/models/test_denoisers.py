from pathlib import Path

import pytest
import torch

from swiftdiff.models import SwiftDiffDenoiser, TransFusionDenoiser, parameter_count

# The reference implementations' state-dict listings (key, shape), copied from ../shared/spec so
# that every clone checks them.
REFERENCE = Path(__file__).parent / "reference"


def reference_shapes(name: str) -> list[tuple[str, tuple[int, ...]]]:
    rows = []
    for line in (REFERENCE / name).read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            key, shape = line.split("\t")
            rows.append((key, tuple(int(n) for n in shape.strip("()").split(",") if n.strip())))
    return rows


def shapes(model: torch.nn.Module) -> list[tuple[str, tuple[int, ...]]]:
    return [(key, tuple(value.shape)) for key, value in model.state_dict().items()]


def test_transfusion_state_dict_equals_the_reference():
    model = TransFusionDenoiser(input_feats=48, num_frames=20, num_layers=3, num_heads=2, latent_dim=32)
    assert shapes(model) == reference_shapes("transfusion_state_dict.tsv")


def test_swiftdiff_state_dict_equals_the_reference():
    model = SwiftDiffDenoiser(input_feats=48, num_frames=20, num_layers=2, latent_dim=64)
    assert shapes(model) == reference_shapes("swiftdiff_state_dict.tsv")


@pytest.mark.parametrize(
    ("feats", "layers", "expected"),
    [(48, 9, 19_726_738), (63, 13, 28_300_521)],  # Table I: 19.73M (H36M), 28.30M (AMASS)
)
def test_transfusion_paper_sizes(feats, layers, expected):
    assert parameter_count(TransFusionDenoiser(input_feats=feats, num_layers=layers, latent_dim=512)) == expected


@pytest.mark.parametrize(
    ("feats", "layers", "dim", "expected"),
    [(48, 12, 768, 15_037_272), (48, 10, 768, 12_666_492), (63, 16, 896, 27_037_983), (63, 10, 896, 17_365_131)],
)
def test_swiftdiff_paper_sizes(feats, layers, dim, expected):
    assert parameter_count(SwiftDiffDenoiser(input_feats=feats, num_layers=layers, latent_dim=dim)) == expected


def test_forward_shapes_and_zero_initialised_output():
    x, cond, t = torch.randn(3, 20, 48), torch.randn(3, 20, 48), torch.tensor([1, 500, 999])
    transfusion = TransFusionDenoiser(input_feats=48, latent_dim=32, num_layers=3, num_heads=2).eval()
    swiftdiff = SwiftDiffDenoiser(input_feats=48, latent_dim=32, num_layers=2).eval()
    for model in (transfusion, swiftdiff):
        out = model(x, t, cond)
        assert out.shape == (3, 20, 48)
        assert torch.count_nonzero(out) == 0  # the output head starts at zero, as in the reference
    assert transfusion(x, t, None).shape == (3, 20, 48)  # the dropped condition of training


def test_swiftdiff_ignores_the_timestep_and_transfusion_does_not():
    torch.manual_seed(0)
    x, cond = torch.randn(2, 20, 48), torch.randn(2, 20, 48)
    transfusion = TransFusionDenoiser(input_feats=48, latent_dim=32, num_layers=3, num_heads=2).eval()
    swiftdiff = SwiftDiffDenoiser(input_feats=48, latent_dim=32, num_layers=2).eval()
    for model in (transfusion, swiftdiff):
        torch.nn.init.normal_(model.out.weight)
    early, late = torch.tensor([1, 1]), torch.tensor([900, 900])
    torch.testing.assert_close(swiftdiff(x, early, cond), swiftdiff(x, late, cond))
    assert not torch.allclose(transfusion(x, early, cond), transfusion(x, late, cond))


def test_constructors_are_keyword_only_and_check_sizes():
    with pytest.raises(TypeError):
        SwiftDiffDenoiser(48)  # type: ignore[misc]
    with pytest.raises(ValueError, match="divisible"):
        TransFusionDenoiser(input_feats=48, latent_dim=30, num_heads=4)
    with pytest.raises(ValueError, match="20 coefficients"):
        SwiftDiffDenoiser(input_feats=48, num_frames=10)
