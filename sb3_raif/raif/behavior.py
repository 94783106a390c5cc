"""Behaviour learning in imagination: actor, critic, lambda-returns (eq. 6-10 of the paper).

From every posterior state of the replayed batch, :func:`imagine` rolls the world model's prior
forward ``H`` steps with actions from the actor (eq. 6), :meth:`Behavior.losses` scores the
imagined steps with the objective ``G`` (eq. 7; by default the reward head, R-AIF adds
``cos(s, sg(s_hat)) - IG`` through ``objective_fn``), computes lambda-returns bootstrapped with
the critic (eq. 8), trains the critic on them (eq. 9: by default the authors' two-hot NLL, as
DreamerV3; the paper's squared error with ``critic_loss="mse"``) and the actor by backpropagating
the normalised advantage through the dynamics (eq. 10).

Trajectory layout (time-major, ``N`` imagined sequences, ``H`` steps), see
:mod:`sb3_raif.common.returns`:

* states ``s_0 .. s_H``: ``traj["deter"] (H+1, N, D)``, ``["stoch"]`` / ``["logits"]``
  ``(H+1, N, S, C)``, ``["feat"] (H+1, N, F)``; ``s_0`` is the (detached) start state;
* ``traj["action"][t]`` ``(H, N, A)``: ``a_t ~ pi(a | sg(s_t))``, which leads to ``s_{t+1}``;
* ``traj["policy_entropy"][t]`` ``(H, N)``: ``H[pi(. | s_t)]``.

:meth:`Behavior.losses` adds ``reward``, ``cont``, ``objective``, ``return``, ``advantage``,
``prior_entropy`` ``(H, N)`` (step-indexed: heads at ``s_{t+1}``) and ``value``, ``weight``
``(H+1, N)`` (state-indexed).

Gradient isolation. The actor loss must reach the actor only. :func:`imagine` and the actor part of
:meth:`Behavior.losses` run inside :func:`~sb3_raif.common.networks.frozen`, which switches off
``requires_grad`` of the world model and the critic (and of any ``frozen_modules``) for the
duration of the forward pass: their outputs stay differentiable with respect to the actions (so
the actor gets the backprop-through-dynamics gradient of eq. 10), but the autograd graph holds no
edge to their weights. ``actor_loss.backward()`` thus leaves world-model and critic ``.grad``
untouched, and skips computing their weight gradients (cheaper than computing and discarding
them). The critic loss is computed on ``sg(features)`` with the critic trainable, so it reaches
the critic only. Callers may therefore backpropagate ``actor_loss + critic_loss`` in one call and
step separate optimisers.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

import torch
from torch import nn

from sb3_raif.common.distributions import (
    BoundedNormal,
    BoundedTanhNormal,
    OneHotDist,
    SquaredErrorDist,
    TwoHotDist,
    make_bins,
)
from sb3_raif.common.networks import MLP, CompiledMethods, frozen
from sb3_raif.common.normalization import ReturnNormalizer
from sb3_raif.common.presets import Preset, get_preset
from sb3_raif.common.returns import lambda_return
from sb3_raif.raif.world_model import WorldModel, tensors_to_floats

__all__ = ["Actor", "Behavior", "Critic", "imagine"]

Traj = dict[str, torch.Tensor]
ObjectiveFn = Callable[[Traj], torch.Tensor]
ExtraLossFn = Callable[[Traj], tuple[torch.Tensor, Mapping[str, Any]]]


ACTOR_DISTS: dict[str, type[BoundedNormal] | type[BoundedTanhNormal]] = {
    "normal": BoundedNormal,
    "tanh_normal": BoundedTanhNormal,
}


class Actor(nn.Module):
    """Policy ``pi_psi(a | s)``: MLP on the model feature -> the ``preset.actor_dist`` distribution.

    ``"tanh_normal"`` (default, the paper's text): :class:`BoundedTanhNormal`, samples inside
    ``(-1, 1)``; ``"normal"`` (the authors' code and DreamerV3): :class:`BoundedNormal`,
    ``Normal(tanh(mean), std)``, samples clipped to the bounds only where they meet the env.

    :param feat_dim: model feature size ``deter + stoch * classes``.
    :param action_dim: action size A (the env's bounds map to ``[-1, 1]^A``).
    :param preset: ``actor_layers``, ``actor_units``, ``actor_min_std``, ``actor_max_std``,
        ``actor_dist``.
    """

    def __init__(self, feat_dim: int, action_dim: int, preset: Preset) -> None:
        super().__init__()
        self.action_dim = int(action_dim)
        self.min_std = preset.actor_min_std
        self.max_std = preset.actor_max_std
        self.dist_class = ACTOR_DISTS[preset.actor_dist]
        self.net = MLP(
            feat_dim, preset.actor_layers, preset.actor_units, 2 * self.action_dim, norm_eps=preset.norm_eps
        )

    def forward(self, feat: torch.Tensor) -> BoundedNormal | BoundedTanhNormal:
        """:param feat: ``(..., F)``. :return: distribution over ``(..., A)`` actions."""
        return self.dist_class.from_output(self.net(feat), self.min_std, self.max_std)

    def act(self, feat: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Action ``(..., A)`` in ``[-1, 1]`` without gradients: ``tanh(mean)`` or a clipped sample."""
        with torch.no_grad():
            dist = self(feat)
            return dist.mode() if deterministic else dist.sample().clamp(-1.0, 1.0)


class Critic(nn.Module):
    """Value ``f_chi(v | s)``: an MLP with a slow EMA copy (DreamerV3), read out as
    ``preset.critic_loss`` says: ``"twohot"`` (the authors' code and DreamerV3: a two-hot
    distribution over symlog bins, :class:`TwoHotDist`) or ``"mse"`` (the paper's eq. 9: one value,
    scored by squared error, :class:`SquaredErrorDist`).

    The output layer starts at zero (every value 0). ``self.slow`` is a frozen copy of ``self.net``
    updated by :meth:`update_slow`; the critic loss regularises towards its prediction.

    :param feat_dim: model feature size.
    :param preset: ``head_layers``, ``head_units``, ``critic_loss``, ``reward_bins``,
        ``bins_low/high``, ``critic_ema``.
    """

    bins: torch.Tensor

    def __init__(self, feat_dim: int, preset: Preset) -> None:
        super().__init__()
        self.mix = preset.critic_ema
        self.two_hot = preset.critic_loss == "twohot"
        self.net = MLP(
            feat_dim,
            preset.head_layers,
            preset.head_units,
            preset.reward_bins if self.two_hot else 1,
            True,
            norm_eps=preset.norm_eps,
        )
        self.slow = copy.deepcopy(self.net).requires_grad_(False)
        self.register_buffer(
            "bins", make_bins(preset.reward_bins, preset.bins_low, preset.bins_high), persistent=False
        )

    def _dist(self, out: torch.Tensor) -> TwoHotDist | SquaredErrorDist:
        return TwoHotDist(out, self.bins) if self.two_hot else SquaredErrorDist(out.squeeze(-1))

    def forward(self, feat: torch.Tensor) -> TwoHotDist | SquaredErrorDist:
        """:param feat: ``(..., F)``. :return: value distribution, ``.mean()`` is ``(...)``."""
        return self._dist(self.net(feat))

    def slow_dist(self, feat: torch.Tensor) -> TwoHotDist | SquaredErrorDist:
        """Value distribution of the slow copy (no gradients)."""
        with torch.no_grad():
            return self._dist(self.slow(feat))

    def trainable_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters of the fast critic only (give these to the critic optimiser)."""
        return self.net.parameters()

    @torch.no_grad()
    def update_slow(self, mix: float | None = None) -> None:
        """``slow <- (1 - mix) * slow + mix * fast`` for every weight (default ``preset.critic_ema``).

        :param mix: EMA mix in ``[0, 1]`` (1 copies the fast critic).
        """
        mix = self.mix if mix is None else float(mix)
        if not 0.0 <= mix <= 1.0:
            raise ValueError(f"mix must be in [0, 1], got {mix}")
        slow: list[torch.Tensor] = list(self.slow.parameters())
        fast = [p.detach() for p in self.net.parameters()]
        torch._foreach_lerp_(slow, fast, mix)


def imagine(world_model: WorldModel, actor: Actor, start: Mapping[str, torch.Tensor], horizon: int) -> Traj:
    """Roll the world-model prior ``horizon`` steps from ``start`` with the actor (eq. 6).

    ``a_t = pi(a | sg(s_t))`` is sampled with the reparameterisation trick and ``s_{t+1} ~
    p(s | s_t, a_t)`` with straight-through one-hot samples, so gradients of any loss on the
    trajectory flow through the dynamics into the actor (backprop for continuous actions, eq. 10).
    The world model runs frozen (see the module docstring): no gradient reaches its weights, and
    ``start`` is detached.

    :param world_model: the :class:`WorldModel`.
    :param actor: the :class:`Actor`.
    :param start: start states ``{"deter": (N, D), "stoch": (N, S, C), "logits": (N, S, C)}``.
    :param horizon: H >= 1.
    :return: the trajectory dict described in the module docstring.
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    rssm = world_model.rssm
    state = {key: start[key].detach() for key in ("deter", "stoch", "logits")}
    if state["deter"].dim() != 2:
        raise ValueError(
            f"start states must be flattened to (N, ...), got deter {tuple(state['deter'].shape)}"
        )
    deters, stochs, logits = [state["deter"]], [state["stoch"]], [state["logits"]]
    feats: list[torch.Tensor] = []
    actions: list[torch.Tensor] = []
    entropies: list[torch.Tensor] = []
    with frozen(world_model):
        for _ in range(horizon):
            feat = rssm.get_feat(state)
            dist = actor(feat.detach())  # DreamerV3: the policy sees sg(s_t)
            action = dist.rsample()
            state = rssm.img_step(state, action)
            feats.append(feat)
            actions.append(action)
            entropies.append(dist.entropy())
            deters.append(state["deter"])
            stochs.append(state["stoch"])
            logits.append(state["logits"])
        feats.append(rssm.get_feat(state))
    return {
        "deter": torch.stack(deters),
        "stoch": torch.stack(stochs),
        "logits": torch.stack(logits),
        "feat": torch.stack(feats),
        "action": torch.stack(actions),
        "policy_entropy": torch.stack(entropies),
    }


class Behavior(CompiledMethods, nn.Module):
    """Actor, critic and return normaliser of the R-AIF agent, with their losses (eq. 7-10).

    :param preset: a :class:`Preset` or its name.
    :param feat_dim: model feature size (``WorldModel.feat_dim``).
    :param action_dim: action size A.
    :param gamma: discount (default ``preset.gamma`` = ``1 - 1/333``).
    :param lam: lambda of the lambda-return (default ``preset.gae_lambda`` = 0.95).
    :param cont_mode: how the continue head becomes the discount of imagined steps: ``"mode"``
        (DreamerV3 / ref: ``1[sigmoid(logit) > 0.5]``, no gradient) or ``"mean"`` (the
        probability, differentiable).
    """

    def __init__(
        self,
        preset: Preset | str,
        feat_dim: int,
        action_dim: int,
        gamma: float | None = None,
        lam: float | None = None,
        cont_mode: str = "mode",
    ) -> None:
        super().__init__()
        preset = get_preset(preset)
        if cont_mode not in ("mode", "mean"):
            raise ValueError(f"cont_mode must be 'mode' or 'mean', got {cont_mode!r}")
        self.preset = preset
        self.gamma = preset.gamma if gamma is None else float(gamma)
        self.lam = preset.gae_lambda if lam is None else float(lam)
        self.cont_mode = cont_mode
        self.actor = Actor(feat_dim, action_dim, preset)
        self.critic = Critic(feat_dim, preset)
        self.return_normalizer = ReturnNormalizer(preset.return_decay, preset.return_low, preset.return_high)

    def actor_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters for the actor optimiser."""
        return self.actor.parameters()

    def critic_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters for the critic optimiser (the fast critic only)."""
        return self.critic.trainable_parameters()

    def update_slow(self, mix: float | None = None) -> None:
        """Alias of :meth:`Critic.update_slow`; call once after every critic step."""
        self.critic.update_slow(mix)

    def _continue(self, logits: torch.Tensor) -> torch.Tensor:
        if self.cont_mode == "mode":
            return (logits > 0).to(logits.dtype)
        return torch.sigmoid(logits)

    # The rollout and the four steps of :meth:`losses` around the objective hook and the
    # (stateful) return normaliser; each is one ``torch.compile`` graph with ``compiled=True``
    # (docs/speed.md has what each saves).
    def _imagine(self, world_model: WorldModel, start: Mapping[str, torch.Tensor], horizon: int) -> Traj:
        """:func:`imagine` with this actor."""
        return imagine(world_model, self.actor, start, horizon)

    def _imagined_heads(
        self, world_model: WorldModel, next_feat: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(r_hat, c)`` of the imagined states ``s_1 .. s_H``, each ``(H, N)``."""
        reward = world_model.reward_dist(next_feat).mean()
        return reward, self._continue(world_model.cont_logits(next_feat))

    def _value_and_return(
        self, feat: torch.Tensor, objective: torch.Tensor, cont: torch.Tensor, first_cont: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Critic values ``(H+1, N)`` (differentiable in the states), lambda-returns ``(H, N)``
        (eq. 8) and the stop-gradient weights ``(H+1, N)``."""
        value = self.critic(feat).mean()
        ret = lambda_return(objective, value[1:], cont, self.gamma, self.lam)
        with torch.no_grad():
            disc = torch.cat([first_cont[None], self.gamma * cont], dim=0)
            weight = torch.cumprod(disc, dim=0)  # weight_0 = start cont
        return value, ret, weight

    def _actor_loss(
        self,
        ret: torch.Tensor,
        value: torch.Tensor,
        scale: torch.Tensor,
        next_logits: torch.Tensor,
        policy_entropy: torch.Tensor,
        weight: torch.Tensor,
        unimix: float,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(advantage, prior entropy, actor loss)`` of eq. 10 (without the extra term).

        The advantage and the policy entropy are weighted by the imagination weights; the
        world-model entropy term is subtracted after the weighting, as the authors' code does
        (``preset.state_entropy_weighted=True`` weights it too)."""
        p = self.preset
        adv = (ret - value[:-1]) / scale  # PEMA(G, v), offsets cancel
        prior_entropy = OneHotDist(next_logits, unimix).entropy()
        actor_terms = -adv - p.actor_entropy * policy_entropy
        state_term = p.state_entropy * prior_entropy
        if p.state_entropy_weighted:
            return adv, prior_entropy, (weight[:-1] * (actor_terms - state_term)).mean()
        return adv, prior_entropy, (weight[:-1] * actor_terms).mean() - state_term.mean()

    def critic_loss(self, feat: torch.Tensor, ret: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """Eq. 9 with DreamerV3's slow-critic regulariser: the two-hot NLL (default, the authors'
        code) or, with ``critic_loss="mse"``, the paper's squared error, on the return and towards
        the slow critic's value."""
        state_feat = feat[:-1].detach()
        dist = self.critic(state_feat)
        slow_mean = self.critic.slow_dist(state_feat).mean()
        critic_terms = -dist.log_prob(ret.detach()) - self.preset.critic_slow_reg * dist.log_prob(slow_mean)
        return (weight[:-1] * critic_terms).mean()

    def losses(
        self,
        world_model: WorldModel,
        start_states: Mapping[str, torch.Tensor],
        objective_fn: ObjectiveFn | None = None,
        extra_actor_loss_fn: ExtraLossFn | None = None,
        start_cont: torch.Tensor | None = None,
        horizon: int | None = None,
        frozen_modules: Iterable[nn.Module] = (),
        compiled: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, float], Traj]:
        """Actor and critic losses from an imagined rollout of every start state.

        * ``G_t = objective_fn(traj)[t]`` ``(H, N)``, default ``r_hat(s_{t+1})`` (reward head mean);
          ``traj["reward"]`` and ``traj["cont"]`` are filled in before the hook is called;
        * ``c_t``: continue head at ``s_{t+1}`` (``cont_mode``); ``weight_0 = start_cont`` (1 -
          is_terminal of the start row), ``weight_t = prod_{k<t} gamma c_k * weight_0``
          (DreamerV3's ``cumprod(gamma * cont) / gamma``, stop-gradient);
        * ``R = lambda_return(G, v(s_{1..H}), c, gamma, lam)``, bootstrapped with ``v(s_H)``, v the
          critic mean (eq. 8);
        * PEMA: the normaliser is updated with ``R``, ``adv = (R - v(s_t)) / S`` (appendix E);
        * actor (eq. 10): ``mean(weight * (-adv - eta H[pi(.|s_t)])) - zeta mean(H[p(s_{t+1}|s_t,
          a_t)])`` (the authors' code; ``preset.state_entropy_weighted`` weights the last term
          too) plus ``extra_actor_loss_fn(traj)[0]`` (the actor-refresh term of R-AIF);
        * critic (eq. 9, DreamerV3): ``mean(weight * (-log p(sg R | sg s_t) - slow_reg * log
          p(v_slow(s_t) | sg s_t)))``.

        :param world_model: the :class:`WorldModel` (frozen here; train it with its own loss).
        :param start_states: posterior states, ``(N, ...)`` or ``(B, T, ...)`` (flattened here);
            detached here.
        :param objective_fn: ``traj -> (H, N)`` per-step objective, run with the world model,
            critic and ``frozen_modules`` frozen.
        :param extra_actor_loss_fn: ``traj -> (scalar loss, metrics)`` added to the actor loss.
        :param start_cont: ``(N,)`` or ``(B, T)`` continue flags of the start rows (default 1).
        :param horizon: imagination horizon (default ``preset.imagination_horizon``).
        :param frozen_modules: further modules used by the hooks that the actor loss must not
            train (e.g. the CRSPP model and the IG ensemble).
        :param compiled: run the rollout, heads, returns and losses as compiled graphs
            (``compile_networks``; sampled actions and latents then use Inductor's random numbers).
        :return: ``(actor_loss, critic_loss, metrics, traj)``.
        """
        p = self.preset
        horizon = p.imagination_horizon if horizon is None else int(horizon)
        lead = start_states["deter"].dim() - 1
        start = {
            key: start_states[key].detach().reshape(-1, *start_states[key].shape[lead:])
            for key in ("deter", "stoch", "logits")
        }
        n = start["deter"].shape[0]
        if start_cont is None:
            first_cont = start["deter"].new_ones(n)
        else:
            first_cont = start_cont.detach().reshape(n).to(start["deter"].dtype)
        extra_metrics: dict[str, Any] = {}

        method = self._compiled_fn if compiled else (lambda name: getattr(self, name))
        with frozen(world_model, self.critic, *frozen_modules):
            traj = method("_imagine")(world_model, start, horizon)
            feat = traj["feat"]
            traj["reward"], traj["cont"] = method("_imagined_heads")(world_model, feat[1:])
            cont = traj["cont"]
            objective = traj["reward"] if objective_fn is None else objective_fn(traj)
            if objective.shape != (horizon, n):
                raise ValueError(
                    f"objective_fn must return shape {(horizon, n)}, got {tuple(objective.shape)}"
                )
            traj["objective"] = objective
            value, ret, weight = method("_value_and_return")(feat, objective, cont, first_cont)
            self.return_normalizer.update(ret)
            scale = self.return_normalizer.scale
            adv, prior_entropy, actor_loss = method("_actor_loss")(
                ret, value, scale, traj["logits"][1:], traj["policy_entropy"], weight, world_model.rssm.unimix
            )
            traj.update(value=value, weight=weight, prior_entropy=prior_entropy)
            traj["return"] = ret
            traj["advantage"] = adv
            if extra_actor_loss_fn is not None:
                extra_loss, extra_mapping = extra_actor_loss_fn(traj)
                extra_metrics = dict(extra_mapping)
                actor_loss = actor_loss + extra_loss

        critic_loss = method("critic_loss")(feat, ret, weight)

        with torch.no_grad():
            raw = {
                "behavior/actor_loss": actor_loss,
                "behavior/critic_loss": critic_loss,
                "behavior/policy_entropy": traj["policy_entropy"].mean(),
                "behavior/prior_entropy": prior_entropy.mean(),
                "behavior/imag_return": ret.mean(),
                "behavior/imag_objective": objective.mean(),
                "behavior/return_scale": scale,
                "behavior/value": value[:-1].mean(),
                "behavior/advantage": adv.mean(),
                "behavior/weight": weight[:-1].mean(),
            }
            raw.update(extra_metrics)
        return actor_loss, critic_loss, tensors_to_floats(raw), traj
