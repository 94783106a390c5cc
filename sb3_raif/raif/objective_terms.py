"""How much each term of G moves the advantage: reward, CRSPP similarity and -IG (eq. 7) of a RAIF.

An ablation that costs nothing (say, IG on mountain car) has two readings: the part carries no
useful signal, or its term is too small beside the others to move the actor. :func:`objective_terms`
tells them apart on a trained agent: it replays batches of the agent's own replay buffer as an
update does (the world-model posterior, CRSPP's posterior, an imagined rollout of every start
state, Algorithm 2), without any optimiser step, and measures each term's share of G over the
rollouts. What reaches the actor is the advantage ``(R - v) / S`` (eq. 8-10, ``S`` the return
scale), so a term whose sum over the horizon varies by a small fraction of ``S`` between rollouts
hardly changes which actions the actor prefers, whatever its mean.
"""

from __future__ import annotations

from typing import Any

import torch as th

from sb3_raif.raif.world_model import detach_states, flatten_states

__all__ = ["objective_terms"]


def _rollout_terms(model: Any, update: int) -> tuple[dict[str, th.Tensor], th.Tensor, float]:
    """The terms of G ``(H, N)``, G itself and the return scale for the batch of update ``update``."""
    policy = model.policy
    samples, _positive = model._sample_batch(update)
    policy.prepare_world_model()
    out: dict[str, th.Tensor] = {}
    _loss, post, _metrics = policy.world_model.loss(samples, embed_out=out)
    starts = flatten_states(detach_states(post))
    pref_start = None
    if policy.crspp is not None:
        _crspp_loss, pref_post, _ = policy.crspp.loss(
            out["embed"], samples.is_first, post, samples.extras["rho"]
        )
        pref_start = flatten_states(detach_states(pref_post))
    objective = policy._objective_fn(pref_start)
    frozen_modules = [m for m in (policy.crspp, policy.info_gain) if m is not None]
    *_losses, metrics, traj = policy.behavior.losses(
        policy.world_model,
        {k: starts[k] for k in ("deter", "stoch", "logits")},
        objective_fn=objective,
        start_cont=samples.cont.reshape(-1),
        frozen_modules=frozen_modules,
    )
    terms = dict(objective.terms) if objective is not None else {"reward": traj["objective"].detach()}
    return terms, traj["objective"].detach(), metrics["behavior/return_scale"]


def objective_terms(model: Any, batches: int = 8) -> dict[str, dict[str, float]]:
    """Each term's statistics over the imagined rollouts of ``batches`` replayed batches.

    The model is left as it was: no optimiser steps, and the return normaliser, which the rollouts
    update, is restored. Batches alternate between M and M+ as training does.

    :param model: a :class:`~sb3_raif.RAIF` (or the dreamer baseline) whose replay buffer holds rows
        (a trained one, or a loaded one after ``load_replay_buffer``)
    :param batches: replayed batches (``B x T`` start states each)
    :return: per term (``reward``, ``similarity``, ``info_gain``, each scaled as in G, the IG with
        its minus sign) and for ``G`` itself: ``mean`` and ``std`` per imagined step, ``horizon_std``
        (the standard deviation over rollouts of the term summed over the horizon), ``of_scale``
        (``horizon_std / S``) and ``corr`` (its correlation with G per step; nan for a constant
        term); ``G`` also has ``scale`` (``S``, the mean over the batches)
    :raises ValueError: ``batches < 1`` or no window of ``sequence_length`` steps in the buffer
    """
    if batches < 1:
        raise ValueError(f"batches must be >= 1, got {batches}")
    buffer = model.replay_buffer
    if buffer is None or buffer.n_valid_windows(model.sequence_length) == 0:
        raise ValueError(
            f"objective_terms needs a replay buffer with windows of {model.sequence_length} steps: "
            "load one with model.load_replay_buffer(path) (the benchmark's checkpoints keep "
            "rl_model_replay_buffer_<steps>_steps.pkl)"
        )
    policy = model.policy
    normalizer = policy.behavior.return_normalizer
    normalizer_state = {k: v.clone() for k, v in normalizer.state_dict().items()}
    was_training, compiled = policy.training, policy.compile_networks
    policy.set_training_mode(False)
    # Eager: a few batches without gradients are not worth compiling graphs for.
    policy.compile_networks = False
    collected: dict[str, list[th.Tensor]] = {}
    scales = []
    try:
        with th.no_grad():
            for update in range(batches):
                terms, g, scale = _rollout_terms(model, update)
                for name, value in {**terms, "G": g}.items():
                    collected.setdefault(name, []).append(value)
                scales.append(scale)
    finally:
        normalizer.load_state_dict(normalizer_state)
        policy.set_training_mode(was_training)
        policy.compile_networks = compiled
        policy.prepare_world_model()
    scale = sum(scales) / len(scales)
    g = th.cat(collected["G"], dim=1).double()
    result: dict[str, dict[str, float]] = {}
    for name, values in collected.items():
        x = th.cat(values, dim=1).double()
        horizon_std = float(x.sum(0).std())
        result[name] = {
            "mean": float(x.mean()),
            "std": float(x.std()),
            "horizon_std": horizon_std,
            "of_scale": horizon_std / scale,
            "corr": float(th.corrcoef(th.stack([x.flatten(), g.flatten()]))[0, 1]),
        }
    result["G"]["scale"] = scale
    return result
