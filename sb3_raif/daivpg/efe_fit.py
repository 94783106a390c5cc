"""Does an expected-free-energy baseline's value fit what it replays, and does its policy follow it?
(A probe of a trained agent, as :mod:`sb3_raif.diagnostics` has for RAIF; it lives beside the
baselines because the diagnostics never import them.)

An agent of DAIVPG-G or Himst-G (``docs/daivpg.md``, ``docs/himst.md``) that never succeeds has two
readings: its objective gives it nothing to follow (before the first success every step of a
sparse task costs about the same, so ``G`` hardly depends on the action), or a bug keeps ``G`` from
its targets or the policy from ``G``. :func:`efe_fit` tells them apart on a trained agent, on
batches of its own replay buffer, without an optimiser step:

* value: ``G(s_t, a_t)`` of the replayed actions beside the window's discounted cost-to-go (the
  replayed step costs to the end of the window or of the episode, bootstrapped there from the slow
  ``G`` as the TD target is: :func:`window_returns`) and beside the one-step TD target it regresses;
* action: how much ``G`` varies over actions at one state (uniform actions in the action box)
  beside how much it varies over states: a ``G`` flat in the action gives the policy nothing to
  follow, whatever it fits;
* policy: ``G`` at the policy's mode beside ``G`` at the replayed action and at uniform actions, and
  the share of uniform actions whose ``G`` is below the mode's (0: the policy picks the lowest ``G``
  there is; 0.5: no better than a random action).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

from sb3_raif.common.buffers import SequenceSamples
from sb3_raif.daivpg.efe import epistemic_value, step_cost
from sb3_raif.daivpg.policies import EFEPolicy
from sb3_raif.diagnostics.objective_terms import require_replay_windows

__all__ = ["efe_fit", "lower_share", "window_returns"]


def window_returns(
    cost: th.Tensor, cont: th.Tensor, valid: th.Tensor, bootstrap: th.Tensor, gamma: float
) -> th.Tensor:
    """The discounted cost-to-go of every transition of a replayed window ``(B, T - 1)``.

    Transition ``t`` goes from row ``t`` to row ``t + 1``; its return is ``cost_t + gamma * c_{t+1} *
    R'``, where ``R'`` is the next transition's return if that one is valid (does not enter a new
    episode) and otherwise the bootstrap ``G_slow(s_{t+1}, a')`` at row ``t + 1``, as at the window's
    last row. A transition that enters a new episode has no return (its value is left as computed;
    mask it with ``valid``).

    :param cost: step costs ``(B, T - 1)`` (:func:`~sb3_raif.daivpg.efe.step_cost`)
    :param cont: continue flags of rows ``1..T-1`` ``(B, T - 1)``: 0 at a true terminal
    :param valid: 1 where transition ``t`` stays in one episode ``(B, T - 1)``
    :param bootstrap: the slow value at every row ``(B, T)``
    :param gamma: the discount
    """
    steps = cost.shape[1]
    returns = th.empty_like(cost)
    after = bootstrap[:, -1]  # the value after the window's last row
    for t in reversed(range(steps)):
        returns[:, t] = cost[:, t] + gamma * cont[:, t] * after
        after = th.where(valid[:, t] > 0, returns[:, t], bootstrap[:, t])
    return returns


def lower_share(others: th.Tensor, chosen: th.Tensor) -> th.Tensor:
    """Per state, the share of the ``K`` values ``others`` ``(K, ...)`` below ``chosen`` ``(...)``."""
    return (others < chosen.unsqueeze(0)).to(chosen.dtype).mean(0)


def _batch(policy: EFEPolicy, samples: SequenceSamples, actions: int) -> dict[str, th.Tensor]:
    """The quantities of one replayed batch, flattened (value rows masked to valid transitions)."""
    world_model, behavior = policy.world_model, policy.behavior
    _loss, post, _metrics = world_model.loss(samples)
    feat = world_model.get_feat(post)
    prior_logits = world_model.rssm.prior_logits(post["deter"])
    epistemic = epistemic_value(post["logits"], prior_logits, policy.epistemic, world_model.rssm.unimix)
    reward = samples.reward[:, 1:].to(feat.dtype)
    cost = step_cost(reward, epistemic[:, 1:], policy.epistemic_scale)
    cont = samples.cont[:, 1:].to(feat.dtype)
    valid = 1.0 - samples.is_first[:, 1:].to(feat.dtype)
    dist = behavior.actor(feat)
    bootstrap = behavior.efe(feat, dist.sample().clamp(-1.0, 1.0), slow=True)
    target = cost + policy.discount * cont * bootstrap[:, 1:]
    returns = window_returns(cost, cont, valid, bootstrap, policy.discount)
    value = behavior.efe(feat[:, :-1], samples.action[:, 1:].to(feat.dtype))
    # every state of the batch, as the policy loss sees them
    mode = dist.mode()
    uniform = th.rand((actions, *mode.shape), device=feat.device, dtype=feat.dtype) * 2 - 1
    g_uniform = behavior.efe(feat.unsqueeze(0).expand(actions, *feat.shape), uniform)
    g_mode = behavior.efe(feat, mode)
    keep = valid.flatten() > 0
    return {
        "value": value.flatten()[keep],
        "return": returns.flatten()[keep],
        "target": target.flatten()[keep],
        "cost": cost.flatten()[keep],
        "reward": reward.flatten()[keep],
        "epistemic": epistemic[:, 1:].flatten()[keep],
        "over_actions_std": g_uniform.std(0).flatten(),
        "uniform_mean": g_uniform.mean(0).flatten(),
        "mode": g_mode.flatten(),
        "lower_share": lower_share(g_uniform, g_mode).flatten(),
        "mode_minus_replayed": (g_mode[:, :-1] - value).flatten()[keep],
        "actor_std": dist.std.mean(-1).flatten(),
    }


def _corr(x: th.Tensor, y: th.Tensor) -> float:
    if x.numel() < 2 or float(x.std()) == 0.0 or float(y.std()) == 0.0:
        return float("nan")
    return float(th.corrcoef(th.stack([x, y]))[0, 1])


def _rmse(x: th.Tensor, y: th.Tensor) -> float:
    return float((x - y).square().mean().sqrt())


def efe_fit(model: Any, batches: int = 8, actions: int = 16, seed: int = 0) -> dict[str, dict[str, float]]:
    """How ``G`` of a trained EFE baseline fits its replayed costs, and how its policy follows ``G``.

    The model is left as it was: no optimiser step, no buffer or normaliser change (the world
    model's posterior and the value are only evaluated).

    :param model: a :class:`~sb3_raif.DAIVPG` or :class:`~sb3_raif.HimstAIF` whose replay buffer
        holds windows of ``sequence_length`` rows (trained, or after ``load_replay_buffer``)
    :param batches: replayed ``B x T`` batches
    :param actions: uniform actions per state for the action statistics
    :param seed: seeds the batches' draw, the policy's draws and the uniform actions (the
        caller's random state is left as it was)
    :return: ``value`` (``mean``, ``std`` of ``G(s_t, a_t)``; ``return_mean``, ``return_std``,
        ``rmse``, ``corr`` against the window's cost-to-go; ``target_mean``, ``td_rmse``, ``td_corr``
        against the one-step target), ``cost`` (``mean``, ``std``; ``reward_mean``,
        ``epistemic_mean``, ``epistemic_std``), ``action`` (``over_actions_std``: the mean over
        states of G's std over uniform actions; ``over_states_std``: the std over states of its mean
        over them; their ratio ``ratio``) and ``policy`` (``mode_minus_uniform``,
        ``mode_minus_replayed``: mean differences of G, negative when the mode is preferred;
        ``lower_share``: the mean share of uniform actions with a lower G than the mode;
        ``actor_std``)
    :raises TypeError: the model is not an EFE baseline
    :raises ValueError: ``batches`` or ``actions`` below 1 (2 for ``actions``), or no window in the buffer
    """
    policy = getattr(model, "policy", None)
    if not isinstance(policy, EFEPolicy):
        raise TypeError(
            f"efe_fit needs a DAIVPG or HimstAIF (an EFE-value policy), got {type(model).__name__} "
            f"with {type(policy).__name__}; RAIF's critic: sb3_raif.diagnostics.objective_terms.head_fit"
        )
    if batches < 1 or actions < 2:
        raise ValueError(f"batches must be >= 1 and actions >= 2, got batches={batches}, actions={actions}")
    require_replay_windows(model, "efe_fit")
    buffer = model.replay_buffer
    rng = np.random.default_rng(seed)
    was_training = policy.training
    policy.set_training_mode(False)
    parts: dict[str, list[th.Tensor]] = {}
    # the bootstrap's policy draws and the uniform actions, without moving the caller's generator
    devices = [policy.device] if policy.device.type == "cuda" else []
    try:
        with th.no_grad(), th.random.fork_rng(devices=devices):
            th.manual_seed(seed)
            for _ in range(batches):
                samples = buffer.sample(
                    model.batch_size, model.sequence_length, env=model.get_vec_normalize_env(), rng=rng
                )
                for name, value in _batch(policy, samples, actions).items():
                    parts.setdefault(name, []).append(value.double())
    finally:
        policy.set_training_mode(was_training)
    x = {name: th.cat(values) for name, values in parts.items()}
    over_actions, over_states = float(x["over_actions_std"].mean()), float(x["uniform_mean"].std())
    return {
        "value": {
            "mean": float(x["value"].mean()),
            "std": float(x["value"].std()),
            "return_mean": float(x["return"].mean()),
            "return_std": float(x["return"].std()),
            "rmse": _rmse(x["value"], x["return"]),
            "corr": _corr(x["value"], x["return"]),
            "target_mean": float(x["target"].mean()),
            "td_rmse": _rmse(x["value"], x["target"]),
            "td_corr": _corr(x["value"], x["target"]),
            "transitions": float(x["value"].numel()),
        },
        "cost": {
            "mean": float(x["cost"].mean()),
            "std": float(x["cost"].std()),
            "reward_mean": float(x["reward"].mean()),
            "epistemic_mean": float(x["epistemic"].mean()),
            "epistemic_std": float(x["epistemic"].std()),
        },
        "action": {
            "over_actions_std": over_actions,
            "over_states_std": over_states,
            "ratio": over_actions / over_states if over_states > 0 else float("nan"),
        },
        "policy": {
            "mode_minus_uniform": float((x["mode"] - x["uniform_mean"]).mean()),
            "mode_minus_replayed": float(x["mode_minus_replayed"].mean()),
            "lower_share": float(x["lower_share"].mean()),
            "actor_std": float(x["actor_std"].mean()),
        },
    }
