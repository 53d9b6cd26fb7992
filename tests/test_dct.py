import math

import pytest
import torch

from swiftdiff.dct import DCTBasis, dct_matrix, idct_matrix, pad_last_frame


@pytest.mark.parametrize("n", [1, 2, 7, 125, 150])
def test_dct_is_orthonormal_and_idct_inverts_it(n):
    d = dct_matrix(n, torch.float64)
    assert d.shape == (n, n)
    torch.testing.assert_close(d @ d.T, torch.eye(n, dtype=torch.float64), atol=1e-12, rtol=0)
    torch.testing.assert_close(idct_matrix(n, torch.float64) @ d, torch.eye(n, dtype=torch.float64), atol=1e-12, rtol=0)


def test_dct_matrix_by_hand_for_n_2():
    s = math.sqrt(0.5)
    expected = torch.tensor([[s, s], [math.cos(math.pi / 4), math.cos(3 * math.pi / 4)]], dtype=torch.float64)
    torch.testing.assert_close(dct_matrix(2, torch.float64), expected)


def test_dct_of_constant_has_only_a_dc_term():
    y = dct_matrix(5, torch.float64) @ torch.ones(5, dtype=torch.float64)
    torch.testing.assert_close(y, torch.tensor([math.sqrt(5), 0, 0, 0, 0], dtype=torch.float64))


def test_rejects_bad_sizes():
    with pytest.raises(ValueError):
        dct_matrix(0)
    with pytest.raises(ValueError):
        DCTBasis(25, 100, n_pre=126)


def test_round_trip_is_exact_on_the_kept_span_and_close_on_smooth_motion():
    basis = DCTBasis(25, 100, dtype=torch.float64)
    n = basis.n_frames
    # Exactly representable: a mix of the first 20 basis functions.
    weights = torch.randn(20, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    x = idct_matrix(n, torch.float64)[:, :20] @ weights  # (N, 3)
    torch.testing.assert_close(basis.inverse(basis.forward(x)), x, atol=1e-12, rtol=0)
    # Smooth motion (a 0.5 Hz swing of 30 cm at 50 Hz): 20 of 125 coefficients keep it to about a
    # millimetre on average; the largest error sits at the window's ends.
    t = torch.arange(n, dtype=torch.float64)[:, None] / 50.0
    smooth = 0.3 * torch.sin(2 * math.pi * 0.5 * t + torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64))
    error = (basis.inverse(basis.forward(smooth)) - smooth).abs()
    assert error.mean() < 2e-3 and error.max() < 2e-2
    assert basis.forward(smooth).shape == (20, 3)


def test_last_frame_padding_and_condition():
    x_obs = torch.arange(2 * 3 * 4, dtype=torch.float64).reshape(2, 3, 4)  # (B, t_his, D)
    padded = pad_last_frame(x_obs, 5)
    assert padded.shape == (2, 8, 4)
    torch.testing.assert_close(padded[:, :3], x_obs)
    torch.testing.assert_close(padded[:, 3:], x_obs[:, -1:].expand(2, 5, 4))
    basis = DCTBasis(3, 5, n_pre=6, dtype=torch.float64)
    torch.testing.assert_close(basis.condition(x_obs), basis.forward(padded))


def test_basis_moves_between_dtypes():
    basis = DCTBasis(25, 100).to("cpu", torch.float64)
    assert basis.dct.dtype == torch.float64 and basis.dct.shape == (20, 125) and basis.idct.shape == (125, 20)
