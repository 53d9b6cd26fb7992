import math

import pytest
import torch

from swiftdiff.objectives import Weights, balance, distillation_mse, error_ratio, relative_change, soften_above

# M = 2 pairs of 1 x 2 outputs.
TEACHER = torch.tensor([[[3.0, 4.0]], [[0.0, 2.0]]])
STUDENT = torch.tensor([[[3.0, 1.0]], [[1.0, 2.0]]])


def test_eq10_mean_of_squared_norms():
    assert distillation_mse(TEACHER, STUDENT) == pytest.approx((9 + 1) / 2)


def test_eq11_mean_of_relative_norms():
    assert error_ratio(TEACHER, STUDENT) == pytest.approx((3 / 5 + 1 / 2) / 2)


def test_eq12_13_relative_change():
    assert relative_change(0.36, 0.355) == pytest.approx(0.005 / 0.355)
    assert relative_change(0.00937, 0.0113) == pytest.approx((0.00937 - 0.0113) / 0.0113)
    with pytest.raises(ValueError):
        relative_change(1.0, 0.0)


def test_eq14_weighted_sum_with_the_paper_weights():
    assert balance(0.1, 0.02, -0.5) == pytest.approx(15 * 0.1 + 15 * 0.02 - 0.5)
    assert math.isclose(balance(1.0, 1.0, 1.0, Weights(a=2, b=3, c=4)), 9.0)


def test_values_above_the_ceiling_are_squashed_into_a_band():
    # ceiling 10, floor 0: the band is 1 wide, 10 + tanh(v - 10) above 10
    assert soften_above(5.0, 10.0, 0.0) == 5.0 and soften_above(10.0, 10.0, 0.0) == 10.0
    assert soften_above(10.0 + math.atanh(0.5), 10.0, 0.0) == pytest.approx(10.5)
    assert soften_above(1e9, 10.0, 0.0) == pytest.approx(11.0)
    # eq. 14's floor is -(b + c) = -16: from -16 to a ceiling of 4 the band is 2 wide
    assert soften_above(4.0 + 2 * math.atanh(0.5), 4.0, -16.0) == pytest.approx(5.0)
    exploded = [soften_above(v, 4.0, -16.0) for v in (3.0, 4.5, 112.0, 177_559.0)]
    assert exploded == sorted(exploded) and exploded[-1] <= 6.0  # the order kept, the scale not stretched
    with pytest.raises(ValueError):
        soften_above(1.0, -20.0, -16.0)
