"""TD(lambda) returns over an imagined trajectory (the lambda-return of eq. 8, as DreamerV3's).

Index convention (time-major, shape ``(H, ...)``, usually ``(H, N)`` with N imagined sequences).
An imagined trajectory has states ``s_0 .. s_H`` (``s_0`` the start state) and H steps; step ``t``
goes from ``s_t`` to ``s_{t+1}``. All three inputs are indexed by the step, and all three are the
heads applied to the state the step *reaches*, i.e. to ``s_1 .. s_H`` (``heads(traj[1:])``):

* ``reward[t]``    = reward of step t, ``r_hat(s_{t+1})`` (for R-AIF the per-step ``G`` signal
  ``r + sim - IG`` of eq. 7 goes here);
* ``continue_[t]`` = probability that the episode goes on after step t, ``c_hat(s_{t+1})``;
* ``value[t]``     = ``v(s_{t+1})``.

Output ``R[t]`` is the return from state ``s_t`` (``t = 0 .. H-1``), the target of ``v(s_t)``::

    R[H]  = bootstrap                       (default: value[H-1] = v(s_H))
    R[t]  = reward[t] + gamma * continue_[t] * ((1 - lam) * value[t] + lam * R[t+1])

which is ``R_t = r_t + gamma c_t ((1 - lam) v_{t+1} + lam R_{t+1})`` with ``v_{t+1} = value[t]``.
"""

from __future__ import annotations

import torch

__all__ = ["lambda_return"]


def lambda_return(
    reward: torch.Tensor,
    value: torch.Tensor,
    continue_: torch.Tensor,
    gamma: float,
    lam: float,
    bootstrap: torch.Tensor | None = None,
) -> torch.Tensor:
    """TD(lambda) return, time-major, step-indexed (see the module docstring for the convention).

    :param reward: ``(H, ...)`` reward of step t (predicted at ``s_{t+1}``).
    :param value: ``(H, ...)`` value ``v(s_{t+1})`` of the state step t reaches.
    :param continue_: ``(H, ...)`` continue probability / flag after step t (0 ends the episode).
    :param gamma: discount factor (``1 - 1/333`` in the paper).
    :param lam: lambda (0.95).
    :param bootstrap: ``(...)`` value used as ``R[H]``; defaults to ``value[-1]`` (``v(s_H)``).
    :return: ``(H, ...)`` returns ``R[t]`` from states ``s_0 .. s_{H-1}``.
    """
    if reward.dim() < 1 or reward.shape[0] == 0:
        raise ValueError(f"reward must have shape (H, ...) with H >= 1, got {tuple(reward.shape)}")
    if value.shape != reward.shape or continue_.shape != reward.shape:
        raise ValueError(
            f"reward {tuple(reward.shape)}, value {tuple(value.shape)} and continue_ "
            f"{tuple(continue_.shape)} must have the same shape"
        )
    if bootstrap is None:
        bootstrap = value[-1]
    elif bootstrap.shape != reward.shape[1:]:
        raise ValueError(f"bootstrap must have shape {tuple(reward.shape[1:])}, got {tuple(bootstrap.shape)}")
    discount = gamma * continue_
    # The part that does not depend on R[t+1] is computed for all steps at once; only the
    # lam-weighted recursion runs over time (never over batch elements).
    interm = reward + discount * (1.0 - lam) * value
    out = []
    last = bootstrap
    for t in range(reward.shape[0] - 1, -1, -1):
        last = interm[t] + discount[t] * lam * last
        out.append(last)
    return torch.stack(out[::-1], dim=0)
