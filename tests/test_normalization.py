"""PEMA return normaliser against hand-computed EMAs (decay 0.99, EMAs start at 0)."""

import pytest
import torch

from sb3_raif.common.normalization import ReturnNormalizer


def test_initial_state_is_identity():
    norm = ReturnNormalizer()
    assert norm.offset.item() == 0.0 and norm.scale.item() == 1.0
    x = torch.tensor([-3.0, 0.0, 7.5])
    torch.testing.assert_close(norm.normalize(x), x)


def test_two_updates_hand_computed():
    norm = ReturnNormalizer()
    # Per5 = 50, Per95 = 950 -> low = .01 * 50 = .5, high = .01 * 950 = 9.5, scale = 9
    norm.update(torch.linspace(0.0, 1000.0, 1001))
    assert norm.offset.item() == pytest.approx(0.5, abs=1e-5)
    assert norm.scale.item() == pytest.approx(9.0, abs=1e-5)
    assert norm.normalize(torch.tensor(10.0)).item() == pytest.approx(9.5 / 9.0, abs=1e-5)
    # Per5 = 5, Per95 = 95 -> low = .99 * .5 + .05 = .545, high = .99 * 9.5 + .95 = 10.355
    norm.update(torch.linspace(0.0, 100.0, 101).reshape(101, 1))
    assert norm.low.item() == pytest.approx(0.545, abs=1e-5)
    assert norm.high.item() == pytest.approx(10.355, abs=1e-5)
    assert norm.scale.item() == pytest.approx(9.81, abs=1e-5)
    assert norm.normalize(torch.tensor(0.545)).item() == pytest.approx(0.0, abs=1e-6)


def test_scale_floored_at_one():
    norm = ReturnNormalizer()
    norm.update(torch.linspace(0.0, 100.0, 101))  # low = .05, high = .95 -> spread .9 < 1
    assert norm.scale.item() == 1.0
    assert norm.normalize(torch.tensor(2.0)).item() == pytest.approx(1.95, abs=1e-6)


def test_custom_decay():
    norm = ReturnNormalizer(decay=0.5)
    norm.update(torch.linspace(0.0, 1000.0, 1001))  # low = 25, high = 475
    assert norm.offset.item() == pytest.approx(25.0, abs=1e-3)
    assert norm.scale.item() == pytest.approx(450.0, abs=1e-3)


def test_state_dict_round_trip():
    norm = ReturnNormalizer()
    norm.update(torch.linspace(-300.0, 700.0, 1001))
    state = norm.state_dict()
    assert set(state) == {"low", "high"}
    other = ReturnNormalizer()
    other.load_state_dict(state)
    assert other.offset.item() == norm.offset.item() and other.scale.item() == norm.scale.item()
    x = torch.randn(4, 3) * 50
    torch.testing.assert_close(other.normalize(x), norm.normalize(x))


def test_gradient_flows_through_x_only():
    norm = ReturnNormalizer()
    ret = torch.linspace(0.0, 1000.0, 1001, requires_grad=True)
    norm.update(ret)
    assert not norm.low.requires_grad and not norm.high.requires_grad
    x = torch.tensor([3.0], requires_grad=True)
    norm.normalize(x).sum().backward()
    assert x.grad.item() == pytest.approx(1.0 / 9.0, abs=1e-5)


def test_offset_is_a_copy_and_empty_update_rejected():
    norm = ReturnNormalizer()
    off = norm.offset
    norm.update(torch.linspace(0.0, 1000.0, 1001))
    assert off.item() == 0.0
    with pytest.raises(ValueError):
        norm.update(torch.zeros(0))
    with pytest.raises(ValueError):
        ReturnNormalizer(decay=1.0)
