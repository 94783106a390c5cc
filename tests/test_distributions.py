"""symlog/symexp, two-hot, straight-through one-hot with unimix, bounded tanh-normal."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_raif.common.distributions import (
    BoundedTanhNormal,
    OneHotDist,
    SquaredErrorDist,
    TwoHotDist,
    kl_categorical,
    make_bins,
    symexp,
    symlog,
    twohot_decode,
    twohot_encode,
    unimix_probs,
)

E = math.e

# ---------------------------------------------------------------------------- symlog / symexp


def test_symlog_known_values():
    x = torch.tensor([0.0, E - 1, -(E - 1), E**2 - 1])
    torch.testing.assert_close(symlog(x), torch.tensor([0.0, 1.0, -1.0, 2.0]))
    torch.testing.assert_close(symexp(torch.tensor([1.0, -2.0])), torch.tensor([E - 1, -(E**2 - 1)]))


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=-1e8, max_value=1e8, allow_nan=False))
def test_symexp_inverts_symlog(x):
    t = torch.tensor(x, dtype=torch.float64)
    assert symexp(symlog(t)).item() == pytest.approx(x, rel=1e-9, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=-30.0, max_value=30.0, allow_nan=False))
def test_symlog_inverts_symexp(y):
    t = torch.tensor(y, dtype=torch.float64)
    assert symlog(symexp(t)).item() == pytest.approx(y, rel=1e-9, abs=1e-12)


# ---------------------------------------------------------------------------- two-hot


def test_default_bins():
    bins = make_bins()
    assert bins.shape == (255,)
    assert bins[0].item() == -20.0 and bins[-1].item() == 20.0 and bins[127].item() == 0.0
    torch.testing.assert_close(bins.diff(), torch.full((254,), 40.0 / 254))


def test_twohot_hand_values():
    bins = torch.tensor([-1.0, 0.0, 1.0])
    y = symexp(torch.tensor([0.25, -0.5, 1.0, -1.0, 0.0, 50.0, -50.0]))
    expected = torch.tensor(
        [
            [0.0, 0.75, 0.25],
            [0.5, 0.5, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],  # beyond the last bin: clamped
            [1.0, 0.0, 0.0],
        ]
    )
    torch.testing.assert_close(twohot_encode(y, bins), expected)


def test_twohot_round_trip_default_bins():
    bins = make_bins()
    y = torch.tensor([-1e6, -1234.5, -3.7, -1.0, 0.0, 1e-3, 0.5, 2.0, 1e3, 4.4e8])
    target = twohot_encode(y, bins)
    assert target.shape == (10, 255)
    torch.testing.assert_close(target.sum(-1), torch.ones(10))
    assert ((target > 0).sum(-1) <= 2).all()
    torch.testing.assert_close(twohot_decode(target, bins), y, rtol=1e-4, atol=1e-5)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(min_value=-1e7, max_value=1e7, allow_nan=False), min_size=1, max_size=8))
def test_twohot_round_trip_property(values):
    bins = make_bins(dtype=torch.float64)
    y = torch.tensor(values, dtype=torch.float64)
    target = twohot_encode(y, bins)
    nonzero = target.nonzero()
    # the (at most two) weighted bins are neighbours
    for row in range(len(values)):
        idx = nonzero[nonzero[:, 0] == row, 1]
        assert len(idx) in (1, 2) and (len(idx) == 1 or idx[1] - idx[0] == 1)
    torch.testing.assert_close(twohot_decode(target, bins), y, rtol=1e-9, atol=1e-9)


def test_twohot_batched_shape():
    bins = make_bins(num_bins=41, low=-5.0, high=5.0)
    y = torch.randn(4, 6, 3) * 10
    assert twohot_encode(y, bins).shape == (4, 6, 3, 41)


def test_twohot_dist_mean_and_log_prob():
    bins = torch.tensor([-1.0, 0.0, 1.0])
    probs = torch.tensor([0.2, 0.3, 0.5])
    dist = TwoHotDist(torch.log(probs), bins)
    # symexp(-.2 + .5) = e^.3 - 1
    assert dist.mean().item() == pytest.approx(math.exp(0.3) - 1, rel=1e-6)
    # target of symexp(.25) = [0, .75, .25]
    expected = 0.75 * math.log(0.3) + 0.25 * math.log(0.5)
    assert dist.log_prob(symexp(torch.tensor(0.25))).item() == pytest.approx(expected, rel=1e-6)
    assert TwoHotDist(torch.zeros(5, 3), bins).mean().abs().max().item() < 1e-6


def test_twohot_dist_fits_target_by_gradient_descent():
    bins = make_bins()
    logits = torch.zeros(3, 255, requires_grad=True)
    target = torch.tensor([-150.0, 0.3, 42.0])
    opt = torch.optim.Adam([logits], lr=0.1)
    for _ in range(300):
        opt.zero_grad()
        (-TwoHotDist(logits, bins).log_prob(target).sum()).backward()
        opt.step()
    torch.testing.assert_close(TwoHotDist(logits, bins).mean().detach(), target, rtol=0.05, atol=0.05)


def test_twohot_dist_rejects_wrong_bins():
    with pytest.raises(ValueError):
        TwoHotDist(torch.zeros(2, 5), make_bins(num_bins=7))


def test_squared_error_dist_is_a_unit_gaussian_up_to_its_constant():
    value = torch.tensor([0.0, -3.0, 250.0])
    dist = SquaredErrorDist(value)
    assert torch.equal(dist.mean(), value) and torch.equal(dist.mode(), value)
    y = torch.tensor([2.0, -3.0, 240.0])
    torch.testing.assert_close(dist.log_prob(y), torch.tensor([-2.0, 0.0, -50.0]))
    normal = torch.distributions.Normal(value, 1.0)
    torch.testing.assert_close(
        dist.log_prob(y) - normal.log_prob(y), torch.full((3,), 0.5 * math.log(2 * math.pi))
    )


# ---------------------------------------------------------------------------- one-hot / unimix


def test_unimix_floor():
    logits = torch.tensor([[[100.0, 0.0, 0.0, 0.0]]])
    probs = OneHotDist(logits, unimix=0.01).probs
    torch.testing.assert_close(probs, torch.tensor([[[0.9925, 0.0025, 0.0025, 0.0025]]]))
    assert unimix_probs(logits, 0.0)[..., 1:].max().item() < 1e-30
    random_probs = unimix_probs(torch.randn(8, 5, 6) * 30, 0.01)
    assert random_probs.min().item() >= 0.01 / 6 - 1e-7
    torch.testing.assert_close(random_probs.sum(-1), torch.ones(8, 5))


def test_sample_is_one_hot_with_matching_frequencies():
    torch.manual_seed(0)
    logits = torch.log(torch.tensor([0.1, 0.2, 0.7])).expand(20000, 1, 3)
    sample = OneHotDist(logits, unimix=0.0).sample()
    assert sample.shape == (20000, 1, 3)
    torch.testing.assert_close(sample.sum(-1), torch.ones(20000, 1))
    assert ((sample - sample.round()).abs() < 1e-6).all()
    freq = sample.mean(0)[0]
    torch.testing.assert_close(freq, torch.tensor([0.1, 0.2, 0.7]), atol=0.015, rtol=0)


def test_straight_through_gradient():
    torch.manual_seed(1)
    logits = torch.randn(4, 3, 5, requires_grad=True)
    w = torch.randn(4, 3, 5)
    for method in ("sample", "mode"):
        dist = OneHotDist(logits)
        (getattr(dist, method)() * w).sum().backward()
        grad_st = logits.grad.clone()
        logits.grad = None
        # straight-through: the gradient is that of sum(w * probs)
        (unimix_probs(logits, 0.01) * w).sum().backward()
        torch.testing.assert_close(grad_st, logits.grad)
        assert grad_st.abs().sum() > 0
        logits.grad = None


def test_mode_log_prob_entropy():
    logits = torch.tensor([[[0.0, 3.0, 1.0], [2.0, 0.0, 0.0]]])
    dist = OneHotDist(logits)
    torch.testing.assert_close(dist.mode().detach(), torch.tensor([[[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]]))
    uniform = OneHotDist(torch.zeros(2, 3, 4))
    # three uniform categoricals of 4 classes
    torch.testing.assert_close(uniform.log_prob(uniform.mode()), torch.full((2,), 3 * math.log(0.25)))
    torch.testing.assert_close(uniform.entropy(), torch.full((2,), 3 * math.log(4.0)))


def test_kl_categorical():
    torch.manual_seed(2)
    p_logits, q_logits = torch.randn(6, 4, 5), torch.randn(6, 4, 5)
    kl = kl_categorical(p_logits, q_logits)
    assert kl.shape == (6,)
    p = torch.distributions.Categorical(probs=unimix_probs(p_logits, 0.01))
    q = torch.distributions.Categorical(probs=unimix_probs(q_logits, 0.01))
    torch.testing.assert_close(kl, torch.distributions.kl_divergence(p, q).sum(-1))
    assert (kl > 0).all()
    torch.testing.assert_close(kl_categorical(p_logits, p_logits), torch.zeros(6))


# ---------------------------------------------------------------------------- tanh-normal actor


def test_std_bounds():
    raw = torch.tensor([-1e4, -50.0, -2.0, 0.0, 50.0, 1e4])
    std = BoundedTanhNormal(torch.zeros(6), raw).std
    assert (std >= 0.1).all() and (std <= 1.0).all()
    assert std[0].item() == pytest.approx(0.1) and std[-1].item() == pytest.approx(1.0)
    assert std[2].item() == pytest.approx(0.55)  # 0.9 * sigmoid(0) + 0.1
    std2 = BoundedTanhNormal(torch.zeros(1), torch.zeros(1), min_std=0.2, max_std=0.4).std
    assert std2.item() == pytest.approx(0.2 * torch.sigmoid(torch.tensor(2.0)).item() + 0.2)


def test_log_prob_matches_torch_transformed_distribution():
    torch.manual_seed(3)
    mean, raw = torch.randn(7, 3, dtype=torch.float64), torch.randn(7, 3, dtype=torch.float64)
    dist = BoundedTanhNormal(mean, raw)
    reference = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean, dist.std), [torch.distributions.TanhTransform()]
    )
    action = torch.rand(7, 3, dtype=torch.float64) * 1.8 - 0.9
    torch.testing.assert_close(dist.log_prob(action), reference.log_prob(action).sum(-1))


def test_density_integrates_to_one():
    dist = BoundedTanhNormal(
        torch.tensor([0.3], dtype=torch.float64), torch.tensor([-2.0], dtype=torch.float64)
    )
    a = torch.linspace(-1 + 1e-9, 1 - 1e-9, 200001, dtype=torch.float64).unsqueeze(-1)
    density = dist.log_prob(a).exp()
    assert torch.trapezoid(density, a[:, 0]).item() == pytest.approx(1.0, abs=1e-4)


def test_log_prob_finite_on_bounds():
    dist = BoundedTanhNormal(torch.zeros(2, 2), torch.zeros(2, 2))
    lp = dist.log_prob(torch.tensor([[1.0, -1.0], [1.0, 0.0]]))
    assert torch.isfinite(lp).all()


def test_sampling_and_mode():
    torch.manual_seed(4)
    mean = torch.tensor([[0.5, -2.0]], requires_grad=True)
    dist = BoundedTanhNormal(mean.expand(5000, 2), torch.zeros(5000, 2))
    action, log_prob = dist.sample_and_log_prob()
    assert action.shape == (5000, 2) and log_prob.shape == (5000,)
    assert (action.abs() < 1).all()
    torch.testing.assert_close(log_prob, dist.log_prob(action), rtol=1e-4, atol=1e-3)
    action.sum().backward()  # reparameterised: gradient reaches the mean
    assert mean.grad is not None and (mean.grad > 0).all()
    torch.testing.assert_close(dist.mode()[0], torch.tanh(torch.tensor([0.5, -2.0])))
    assert not dist.sample().requires_grad
    # median of tanh(u) is tanh(mean)
    torch.testing.assert_close(
        dist.rsample().median(0).values.detach(), dist.mode()[0].detach(), atol=0.05, rtol=0
    )


def test_entropy_is_pre_tanh_gaussian_entropy():
    dist = BoundedTanhNormal(torch.zeros(3, 2), torch.full((3, 2), -2.0))
    expected = 2 * (0.5 * math.log(2 * math.pi * math.e) + math.log(0.55))
    torch.testing.assert_close(dist.entropy(), torch.full((3,), expected))


def test_from_output_and_validation():
    out = torch.tensor([[0.1, 0.2, -2.0, 0.0]])
    dist = BoundedTanhNormal.from_output(out)
    torch.testing.assert_close(dist.mean, torch.tensor([[0.1, 0.2]]))
    assert dist.std[0, 0].item() == pytest.approx(0.55)
    with pytest.raises(ValueError):
        BoundedTanhNormal(torch.zeros(2), torch.zeros(3))
    with pytest.raises(ValueError):
        BoundedTanhNormal(torch.zeros(2), torch.zeros(2), min_std=0.0)
