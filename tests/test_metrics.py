"""ACR, success rate and relative stability against hand-computed values."""

import math

import pytest

from sb3_raif.common.metrics import (
    average_cumulative_reward,
    relative_stability,
    success_rate,
)


def test_acr():
    assert average_cumulative_reward([1.0, 2.0, 3.0]) == pytest.approx(2.0)  # fewer than window
    assert average_cumulative_reward([1.0, 2.0, 3.0, 4.0], window=4) == pytest.approx(2.5)  # exactly
    assert average_cumulative_reward([1.0, 2.0, 3.0, 4.0, 5.0], window=4) == pytest.approx(3.5)  # more
    assert average_cumulative_reward([-200.0, -150.0, -50.0], window=2) == pytest.approx(-100.0)
    assert math.isnan(average_cumulative_reward([]))


def test_success_rate():
    assert success_rate([True, False, True, True]) == pytest.approx(0.75)
    assert success_rate([True, False, True, True], window=4) == pytest.approx(0.75)
    assert success_rate([True, False, True, True], window=2) == pytest.approx(1.0)
    assert success_rate([1, 0, 1, 0, 0], window=3) == pytest.approx(1 / 3)
    assert math.isnan(success_rate([]))


def test_rs_fewer_than_window():
    # C = [-10 + 11, -5 + 5.5, -20 + 22] = [1, .5, 2]; A = 3.5 / 3 = 7/6; M = 2
    # R-S = |7/6 - 2| / 2 = 5/12
    value = relative_stability([-10.0, -5.0, -20.0], [10, 5, 20], offset=1.1, window=100)
    assert value == pytest.approx(5 / 12)


def test_rs_exactly_window():
    # C = [1, 3, 2]; A = [2]; M = 3; R-S = 1/3
    assert relative_stability([0.0, 2.0, 1.0], [1, 1, 1], offset=1.0, window=3) == pytest.approx(1 / 3)


def test_rs_more_than_window():
    # C = [1, 3, 2, 4]; A = [2, 2.5, 3]; last 2: [2.5, 3]; M = 4 -> mean(1.5/4, 1/4) = 0.3125
    assert relative_stability([1.0, 3.0, 2.0, 4.0], [7, 7, 7, 7], offset=0.0, window=2) == pytest.approx(
        0.3125
    )


def test_rs_max_zero_uses_one():
    # C = [0, -2]; A = -1; M = 0 -> 1; |-1 - 1| / 1 = 2
    assert relative_stability([0.0, -2.0], [0, 0], offset=1.0) == pytest.approx(2.0)


def test_rs_negative_max_uses_absolute_value():
    # C = [-4, -2]; A = -3; M = -2; |-3 + 2| / 2 = 0.5
    assert relative_stability([-4.0, -2.0], [0, 0], offset=1.0) == pytest.approx(0.5)


def test_rs_perfectly_stable_is_zero():
    assert relative_stability([5.0] * 7, [3] * 7, offset=1.0, window=3) == pytest.approx(0.0)


def test_empty_and_validation():
    assert math.isnan(relative_stability([], [], offset=1.0))
    with pytest.raises(ValueError, match="equal lengths"):
        relative_stability([1.0, 2.0], [1], offset=1.0)
    for fn, args in [
        (average_cumulative_reward, ([1.0],)),
        (success_rate, ([True],)),
        (relative_stability, ([1.0], [1], 1.0)),
    ]:
        with pytest.raises(ValueError, match="window"):
            fn(*args, window=0)
