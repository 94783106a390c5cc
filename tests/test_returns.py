"""lambda_return against hand-computed examples.

Convention: index t is step s_t -> s_{t+1}; reward[t], continue_[t], value[t] = v(s_{t+1}) are the
heads at s_{t+1}; R[H] = bootstrap (default value[-1]).
"""

import pytest
import torch

from sb3_raif.common.returns import lambda_return


def _cols(*columns):
    return torch.tensor(columns, dtype=torch.float64).T  # (H, N)


# Two sequences, H = 3, gamma = .9, lam = .5.
# column 0: r = [1, 2, 3], c = [1, 1, .5], v = [10, 20, 30]
#   R3 = 30
#   R2 = 3 + .9 * .5 * (.5 * 30 + .5 * 30)      = 3 + 13.5       = 16.5
#   R1 = 2 + .9 * 1 * (.5 * 20 + .5 * 16.5)     = 2 + .9 * 18.25  = 18.425
#   R0 = 1 + .9 * 1 * (.5 * 10 + .5 * 18.425)   = 1 + .9 * 14.2125 = 13.79125
# column 1: r = [0, 5, 7], c = [1, 0, 1], v = [4, 8, 12]  (the episode ends at step 1)
#   R3 = 12;  R2 = 7 + .9 * 12 = 17.8;  R1 = 5 + 0 = 5;  R0 = 0 + .9 * (.5 * 4 + .5 * 5) = 4.05
REWARD = _cols([1.0, 2.0, 3.0], [0.0, 5.0, 7.0])
CONT = _cols([1.0, 1.0, 0.5], [1.0, 0.0, 1.0])
VALUE = _cols([10.0, 20.0, 30.0], [4.0, 8.0, 12.0])


def test_hand_computed_three_steps():
    ret = lambda_return(REWARD, VALUE, CONT, gamma=0.9, lam=0.5)
    expected = _cols([13.79125, 18.425, 16.5], [4.05, 5.0, 17.8])
    assert ret.shape == (3, 2)
    torch.testing.assert_close(ret, expected)


def test_explicit_bootstrap():
    # column 0, R3 = 100: R2 = 3 + .45 * 65 = 32.25; R1 = 2 + .9 * (10 + 16.125) = 25.5125;
    #                     R0 = 1 + .9 * (5 + 12.75625) = 16.980625
    # column 1, R3 = 0:   R2 = 7 + .9 * (.5 * 12) = 12.4; R1 = 5; R0 = 4.05
    ret = lambda_return(
        REWARD, VALUE, CONT, gamma=0.9, lam=0.5, bootstrap=torch.tensor([100.0, 0.0]).double()
    )
    torch.testing.assert_close(ret, _cols([16.980625, 25.5125, 32.25], [4.05, 5.0, 12.4]))


def test_lambda_one_is_discounted_monte_carlo():
    # Intermediate values are ignored: R2 = 3 + .9 * 30 = 30; R1 = 2 + 27 = 29; R0 = 1 + 26.1 = 27.1
    value = torch.tensor([1000.0, -1000.0, 30.0])
    ret = lambda_return(torch.tensor([1.0, 2.0, 3.0]), value, torch.ones(3), gamma=0.9, lam=1.0)
    torch.testing.assert_close(ret, torch.tensor([27.1, 29.0, 30.0]))


def test_lambda_zero_is_one_step_td():
    # R_t = r_t + gamma * v(s_{t+1}) = [1 + 9, 2 + 18, 3 + 27]
    ret = lambda_return(
        torch.tensor([1.0, 2.0, 3.0]), torch.tensor([10.0, 20.0, 30.0]), torch.ones(3), gamma=0.9, lam=0.0
    )
    torch.testing.assert_close(ret, torch.tensor([10.0, 20.0, 30.0]))


def test_single_step():
    # R0 = 2 + .5 * 10 = 7
    ret = lambda_return(torch.tensor([[2.0]]), torch.tensor([[10.0]]), torch.ones(1, 1), gamma=0.5, lam=0.95)
    torch.testing.assert_close(ret, torch.tensor([[7.0]]))


def test_gradients_reach_reward_and_value():
    reward = REWARD.clone().requires_grad_()
    value = VALUE.clone().requires_grad_()
    lambda_return(reward, value, CONT, gamma=0.9, lam=0.5)[0].sum().backward()
    # dR0/dr0 = 1, dR0/dr1 = gamma * c0 * lam = .45 (column 0)
    assert reward.grad[0, 0].item() == pytest.approx(1.0)
    assert reward.grad[1, 0].item() == pytest.approx(0.45)
    assert value.grad is not None and value.grad.abs().sum() > 0


def test_shape_errors():
    with pytest.raises(ValueError):
        lambda_return(REWARD, VALUE[:2], CONT, gamma=0.9, lam=0.5)
    with pytest.raises(ValueError):
        lambda_return(REWARD, VALUE, CONT, gamma=0.9, lam=0.5, bootstrap=torch.zeros(3))
    with pytest.raises(ValueError):
        lambda_return(torch.zeros(0, 2), torch.zeros(0, 2), torch.zeros(0, 2), gamma=0.9, lam=0.5)
