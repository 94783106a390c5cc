"""How much each term of G moves the advantage: reward, CRSPP similarity and -IG (eq. 7) of a RAIF.

An ablation that costs nothing (say, IG on mountain car) has two readings: the part carries no
useful signal, or its term is too small beside the others to move the actor. :func:`objective_terms`
tells them apart on a trained agent: it replays batches of the agent's own replay buffer as an
update does (the world-model posterior, CRSPP's posterior, an imagined rollout of every start
state, Algorithm 2), without any optimiser step, and measures each term's share of G over the
rollouts. What reaches the actor is the advantage ``(R - v) / S`` (eq. 8-10, ``S`` the return
scale), so a term whose sum over the horizon varies by a small fraction of ``S`` between rollouts
hardly changes which actions the actor prefers, whatever its mean.

A term can also be flat because the head that makes it has not learnt yet: :func:`head_fit` sets the
reward and continue heads beside the replayed rewards and terminations, and the critic beside the
lambda-returns it is trained on (eq. 9). A critic far from its targets bootstraps nothing, and the
returns then see only the ``H`` imagined steps.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch as th

from sb3_raif.raif.world_model import detach_states, flatten_states

__all__ = [
    "Rollout",
    "head_fit",
    "objective_terms",
    "replay_diagnostics",
    "require_replay_windows",
    "rollout_terms",
]


class Rollout(NamedTuple):
    """One replayed update's imagination, as :func:`rollout_terms` returns it."""

    #: each term of G, scaled as it enters G and detached, ``(H, N)``; they add up to ``objective``
    terms: dict[str, th.Tensor]
    #: G per imagined step (eq. 7), ``(H, N)``
    objective: th.Tensor
    #: the return scale ``S`` of eq. 8-10 after this batch
    scale: float
    #: the heads' predictions beside their targets, flattened: ``reward_pred`` / ``reward_target``,
    #: ``cont_pred`` / ``cont_target``, ``value_pred`` / ``value_target``
    heads: dict[str, th.Tensor]
    #: ``Behavior.losses``' trajectory: ``feat`` ``(H+1, N, F)``, ``return`` ``(H, N)``, ``weight``
    #: ``(H+1, N)``, ``value``, ``action``, ...
    trajectory: dict[str, th.Tensor]


def rollout_terms(model: Any, update: int) -> Rollout:
    """Replay the batch of update ``update`` as an update does (world-model posterior, CRSPP's
    posterior, imagination from every start state), without an optimiser step.

    Call it under ``torch.no_grad()``. It moves the agent's return normaliser as an update would;
    :func:`objective_terms` and :func:`head_fit` keep and restore it."""
    policy = model.policy
    samples, _positive = model._sample_batch(update)
    policy.prepare_world_model()
    out: dict[str, th.Tensor] = {}
    world_model = policy.world_model
    _loss, post, _metrics = world_model.loss(samples, embed_out=out)
    feat = world_model.get_feat(post)
    heads = {
        "reward_pred": world_model.reward_dist(feat).mean().flatten(),
        "reward_target": samples.reward.flatten().to(feat.dtype),
        "cont_pred": th.sigmoid(world_model.cont_logits(feat)).flatten(),
        "cont_target": samples.cont.flatten().to(feat.dtype),
    }
    starts = flatten_states(detach_states(post))
    pref_start = None
    if policy.crspp is not None:
        _crspp_loss, pref_post, _ = policy.crspp.loss(
            out["embed"], samples.is_first, post, samples.extras["rho"]
        )
        pref_start = flatten_states(detach_states(pref_post))
    objective = policy.objective_fn(pref_start)
    frozen_modules = [m for m in (policy.crspp, policy.info_gain) if m is not None]
    *_losses, metrics, traj = policy.behavior.losses(
        policy.world_model,
        {k: starts[k] for k in ("deter", "stoch", "logits")},
        objective_fn=objective,
        start_cont=samples.cont.reshape(-1),
        frozen_modules=frozen_modules,
    )
    terms = dict(objective.terms) if objective is not None else {"reward": traj["objective"].detach()}
    # The critic is trained on every imagined step's lambda-return (eq. 9), so compare them all.
    heads["value_pred"] = traj["value"][:-1].detach().flatten()
    heads["value_target"] = traj["return"].detach().flatten()
    return Rollout(terms, traj["objective"].detach(), metrics["behavior/return_scale"], heads, traj)


def require_replay_windows(model: Any, who: str) -> None:
    """Raise ``ValueError`` (``who`` needs ...) unless ``model``'s replay buffer holds a window of
    ``sequence_length`` rows."""
    buffer = model.replay_buffer
    if buffer is None or buffer.n_valid_windows(model.sequence_length) == 0:
        raise ValueError(
            f"{who} needs a replay buffer with windows of {model.sequence_length} steps: "
            "load one with model.load_replay_buffer(path) (the benchmark's checkpoints keep "
            "rl_model_replay_buffer_<steps>_steps.pkl)"
        )


def _replay(model: Any, batches: int) -> tuple[dict[str, th.Tensor], list[float], dict[str, th.Tensor]]:
    """Replay ``batches`` batches without optimiser steps: the terms of G and G ``(H, N * batches)``,
    the return scales and the heads' predictions and targets; the model is left as it was."""
    if batches < 1:
        raise ValueError(f"batches must be >= 1, got {batches}")
    require_replay_windows(model, "replaying G")
    policy = model.policy
    normalizer = policy.behavior.return_normalizer
    normalizer_state = {k: v.clone() for k, v in normalizer.state_dict().items()}
    was_training, compiled = policy.training, policy.compile_networks
    policy.set_training_mode(False)
    # Eager: a few batches without gradients are not worth compiling graphs for.
    policy.compile_networks = False
    collected: dict[str, list[th.Tensor]] = {}
    heads: dict[str, list[th.Tensor]] = {}
    scales = []
    try:
        with th.no_grad():
            for update in range(batches):
                terms, g, scale, fit, _ = rollout_terms(model, update)
                for name, value in {**terms, "G": g}.items():
                    collected.setdefault(name, []).append(value)
                for name, value in fit.items():
                    heads.setdefault(name, []).append(value)
                scales.append(scale)
    finally:
        normalizer.load_state_dict(normalizer_state)
        policy.set_training_mode(was_training)
        policy.compile_networks = compiled
        policy.prepare_world_model()
    terms_cat = {name: th.cat(values, dim=1).double() for name, values in collected.items()}
    heads_cat = {name: th.cat(values).double() for name, values in heads.items()}
    return terms_cat, scales, heads_cat


def _corr(x: th.Tensor, y: th.Tensor) -> float:
    return float(th.corrcoef(th.stack([x, y]))[0, 1])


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
    collected, scales, _heads = _replay(model, batches)
    return _term_stats(collected, scales)


def _term_stats(collected: dict[str, th.Tensor], scales: list[float]) -> dict[str, dict[str, float]]:
    scale = sum(scales) / len(scales)
    g = collected["G"]
    result: dict[str, dict[str, float]] = {}
    for name, x in collected.items():
        horizon_std = float(x.sum(0).std())
        result[name] = {
            "mean": float(x.mean()),
            "std": float(x.std()),
            "horizon_std": horizon_std,
            "of_scale": horizon_std / scale,
            "corr": _corr(x.flatten(), g.flatten()),
        }
    result["G"]["scale"] = scale
    return result


def head_fit(model: Any, batches: int = 8) -> dict[str, dict[str, float]]:
    """How close the reward head, the continue head and the critic are to what they are trained on.

    Replays batches as :func:`objective_terms` does (no optimiser step, the model left as it was):
    the reward and continue heads on the world-model posterior of every replayed row beside its
    reward and continue flag (eq. 4), and the critic ``v(s_t)`` of every imagined step beside its
    lambda-return (eq. 8-9). A head that still predicts about one value for every row (``pred_std``
    near 0, ``rmse`` near ``target_std``) carries no signal into G or the returns.

    :param model: as for :func:`objective_terms`
    :param batches: replayed batches
    :return: for ``reward``, ``continue`` and ``critic``: ``pred_mean``, ``pred_std``,
        ``target_mean``, ``target_std``, ``rmse`` and ``corr`` (nan where either side is constant);
        ``continue`` also has ``terminal_rows`` (replayed rows with a termination) and
        ``pred_at_terminal`` (the head's mean continue probability on them; nan if none)
    :raises ValueError: as :func:`objective_terms`
    """
    _terms, _scales, heads = _replay(model, batches)
    return _fit_stats(heads)


def _fit_stats(heads: dict[str, th.Tensor]) -> dict[str, dict[str, float]]:
    result: dict[str, dict[str, float]] = {}
    for name, key in (("reward", "reward"), ("continue", "cont"), ("critic", "value")):
        pred, target = heads[f"{key}_pred"], heads[f"{key}_target"]
        result[name] = {
            "pred_mean": float(pred.mean()),
            "pred_std": float(pred.std()),
            "target_mean": float(target.mean()),
            "target_std": float(target.std()),
            "rmse": float((pred - target).square().mean().sqrt()),
            "corr": _corr(pred, target),
        }
    terminal = heads["cont_target"] < 0.5
    result["continue"]["terminal_rows"] = float(terminal.sum())
    result["continue"]["pred_at_terminal"] = (
        float(heads["cont_pred"][terminal].mean()) if bool(terminal.any()) else float("nan")
    )
    return result


def replay_diagnostics(
    model: Any, batches: int = 8
) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    """:func:`objective_terms` and :func:`head_fit` from one replay of the same batches.

    :param model: as for :func:`objective_terms`
    :param batches: replayed batches
    :return: ``(terms, fit)`` as the two functions return them
    :raises ValueError: as :func:`objective_terms`
    """
    collected, scales, heads = _replay(model, batches)
    return _term_stats(collected, scales), _fit_stats(heads)
