"""Contrastive recurrent state prior preference model, CRSPP (section 3.2 of the paper, eq. 5).

CRSPP is a second RSSM without actions: a posterior ``q_phi(s_t | o_t)`` (``h_t`` and the
observation embedding) and an action-free transition prior ``p_phi(s_t | s_{t-1})``. It reads the
*same* encoder embedding as the world model (the caller passes ``WorldModel`` embeddings; the
world model and CRSPP share one optimiser, so gradients may flow into the shared encoder). Its
states are dicts with the keys and sizes of the world model's RSSM states:

* ``"deter"``  ``(..., D)``: its own GRU state (``D = preset.deter``);
* ``"stoch"``  ``(..., S, C)``: straight-through one-hot sample (``S = preset.stoch``,
  ``C = preset.classes``);
* ``"logits"`` ``(..., S, C)``: raw logits (the 1 % unimix is applied by
  :class:`~sb3_raif.common.distributions.OneHotDist` and in the KL, never stored),

so :meth:`CRSPP.get_feat` has the dimension of ``WorldModel.feat_dim`` and the cosine similarity
of eq. 5 (training) and of ``G`` (eq. 7-8, behaviour) compares like with like.

Training (eq. 5), per step ``t`` of a replayed ``B x T`` batch with preference rates ``rho_t``
(self-revision, appendix C; ``rho_t`` belongs to ``o_t``):

``L_t = max(0, sgn rho_t) * KLbal(q_phi(s|o_t) || p_phi(s|s_{t-1}))
        - contrast_scale * rho_t * cos(feat(s_hat_t), sg(feat(s_t)))``

with ``s_hat_t ~ q_phi`` (CRSPP posterior sample) and ``s_t`` the world-model posterior sample
(or, with ``preset.crspp_target="expected"``, the cosine's exact expectation over that sample:
:func:`expected_cosine_to_sample`; with ``"mode"``, the posterior's most likely classes).

Behaviour (eq. 7-8): :meth:`CRSPP.imagine` rolls the action-free prior ``H`` steps from the CRSPP
posterior of every start row ("preference rollout"); the behaviour objective compares it with the
world model's imagined states, ``cos(s_tau, sg(s_hat_tau))``.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from sb3_raif.common.distributions import unimix_probs
from sb3_raif.common.networks import LayerNormGRUCell
from sb3_raif.common.presets import Preset
from sb3_raif.raif.world_model import LatentStateModel, tensors_to_floats

__all__ = [
    "CRSPP",
    "balanced_kl_per_step",
    "class_agreement",
    "cosine_to_target",
    "expected_cosine_to_sample",
    "require_crspp",
]

State = dict[str, torch.Tensor]


def require_crspp(policy: nn.Module, who_needs: str) -> CRSPP:
    """``policy.crspp``, or a ValueError for a model built without it.

    :param who_needs: what needs it, with its verb: ``"preferred images need"``
    """
    crspp = getattr(policy, "crspp", None)
    if crspp is None:
        raise ValueError(
            f"{who_needs} the CRSPP model: this model was built without it "
            "(use_crspp=False, as Dreamer, DAIVPG and HimstAIF are)"
        )
    return crspp


def balanced_kl_per_step(
    post_logits: torch.Tensor,
    prior_logits: torch.Tensor,
    unimix: float,
    free_bits: float,
    dyn_scale: float,
    rep_scale: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-step KL balancing with free bits (appendix B; same math as ``RSSM.kl_loss``).

    ``dyn_t = max(free, KL(sg(q) || p))`` trains the prior, ``rep_t = max(free, KL(q || sg(p)))``
    the posterior, each summed over the ``stoch`` categoricals and clipped per step. Unlike
    ``RSSM.kl_loss`` nothing is averaged here, so the caller can mask steps (eq. 5 keeps the KL of
    steps with ``rho_t > 0`` only). The unimix'd probabilities and their logs are computed once
    and shared by both terms (the two KLs differ only in where the stop-gradient sits).

    :param post_logits: ``(..., S, C)`` raw posterior logits.
    :param prior_logits: ``(..., S, C)`` raw prior logits.
    :param unimix: uniform mix applied to both distributions.
    :param free_bits: clip value of each term (nats).
    :param dyn_scale: weight of the dyn term (0.5).
    :param rep_scale: weight of the rep term (0.1).
    :return: ``(loss_t, kl_t)``, both ``(...)``: ``dyn_scale * dyn_t + rep_scale * rep_t`` (with
        gradients) and the raw, unclipped ``KL(q || p)`` (detached, for metrics).
    """
    q = unimix_probs(post_logits, unimix)
    p = unimix_probs(prior_logits, unimix)
    log_q, log_p = torch.log(q), torch.log(p)
    q_sg, log_q_sg, log_p_sg = q.detach(), log_q.detach(), log_p.detach()
    dyn_raw = (q_sg * (log_q_sg - log_p)).sum((-1, -2))
    rep_raw = (q * (log_q - log_p_sg)).sum((-1, -2))
    loss = dyn_scale * dyn_raw.clamp(min=free_bits) + rep_scale * rep_raw.clamp(min=free_bits)
    return loss, dyn_raw.detach()


def expected_cosine_to_sample(
    x: torch.Tensor, deter: torch.Tensor, probs: torch.Tensor, eps: float = 1e-8
) -> torch.Tensor:
    """``E_s[cos(x, sg(concat(deter, flat(s))))]`` over one-hot ``s ~ probs``, exactly.

    Every one-hot sample of ``S`` categoricals has the norm ``sqrt(S)``, so the target's norm
    ``sqrt(|deter|^2 + S)`` does not depend on the draw and the expectation moves into the dot
    product: ``x . concat(deter, flat(probs)) / (|x| sqrt(|deter|^2 + S))``. Differentiable in
    ``x`` only.

    :param x: ``(..., D + S * C)`` features.
    :param deter: ``(..., D)`` the target's deterministic part.
    :param probs: ``(..., S, C)`` the target's class probabilities (unimix'd, as it is sampled).
    :return: ``(...)``.
    """
    with torch.no_grad():
        mean = torch.cat([deter, probs.flatten(-2)], dim=-1)
        norm = torch.sqrt((deter * deter).sum(-1) + probs.shape[-2])
    return torch.linalg.vecdot(x, mean) / (torch.linalg.vector_norm(x, dim=-1).clamp(min=eps) * norm)


def class_agreement(states: Mapping[str, torch.Tensor], target: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """Share of the ``S`` categoricals whose most likely class is the target's (``1 / C`` by chance).

    Goal images decode these modes, so they need it high (docs/pictures.md).

    :param states: ``{"logits": (..., S, C)}``.
    :param target: ``{"logits": ...}``, or without logits ``{"stoch": (..., S, C)}`` (its classes).
    :return: a scalar tensor, the mean over all leading dimensions and categoricals.
    """
    reference = target["logits"] if "logits" in target else target["stoch"]
    return (states["logits"].argmax(-1) == reference.argmax(-1)).float().mean()


def cosine_to_target(x: torch.Tensor, target: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """``cos(x, sg(target))`` over the last dimension, differentiable in ``x`` only.

    The value of ``F.cosine_similarity(x, target.detach(), eps=eps)`` (each norm clamped at ``eps``)
    with the target normalised once without gradients and one dot product per row: about half the
    time of ``F.cosine_similarity`` forward and backward on the ``(H, N, F)`` imagined features
    (which also differentiates the target; docs/speed.md has the numbers).

    :param x: ``(..., F)``.
    :param target: ``(..., F)``, treated as a constant.
    :return: ``(...)``.
    """
    with torch.no_grad():
        unit = target / torch.linalg.vector_norm(target, dim=-1, keepdim=True).clamp(min=eps)
    return torch.linalg.vecdot(x, unit) / torch.linalg.vector_norm(x, dim=-1).clamp(min=eps)


class CRSPP(LatentStateModel):
    """Action-free RSSM prior preference model (eq. 5), sized like the world model's RSSM.

    * transition / prior ``p_phi(s_t | s_{t-1})``: ``x = SiLU(LN(W_s s_{t-1}))``,
      ``h_t = GRU(x, h_{t-1})``, ``logits = W_p SiLU(LN(W_o h_t))`` (the world model's RSSM
      without the action input);
    * posterior ``q_phi(s_t | o_t)``: ``logits = W_q SiLU(LN(W_h h_t + W_e embed_t))``.

    Heads and feature are the world model's (:class:`~sb3_raif.raif.world_model.LatentStateModel`),
    with parameters of its own. The initial state, where filtering starts and resets, is the
    world model's (``preset.crspp_initial="world_model"``, the authors' code, in which both
    models are one module): ``initial_model``'s :meth:`initial`, trained by both losses. With
    ``"own"``, or without an ``initial_model``, CRSPP uses an initial state of its own
    (``preset.rssm_initial``).

    :param embed_dim: size E of the (shared) encoder embedding, ``WorldModel.encoder.out_dim``.
    :param preset: sizes and constants (``deter``, ``stoch``, ``classes``, ``rssm_units``,
        ``norm_eps``, ``unimix``, ``free_bits``, ``kl_dyn``, ``kl_rep``, ``contrast_scale``,
        ``crspp_initial``).
    :param initial_model: the world model's RSSM, whose initial state CRSPP starts from. It is
        referenced, not registered as a submodule: its parameters stay the world model's (one
        optimiser trains both, as the authors'), and CRSPP's ``state_dict`` does not repeat them.
    """

    def __init__(self, embed_dim: int, preset: Preset, initial_model: LatentStateModel | None = None) -> None:
        super().__init__(embed_dim, preset)
        # Plain attribute, outside the module tree (nn.Module would register it as a submodule).
        self.__dict__["_initial_model"] = initial_model
        units, eps = preset.rssm_units, preset.norm_eps
        # prior path (img_step): no action input
        self.img_in = nn.Sequential(
            nn.Linear(preset.stoch * preset.classes, units, bias=False),
            nn.LayerNorm(units, eps=eps),
            nn.SiLU(),
        )
        self.gru = LayerNormGRUCell(units, preset.deter, eps)

    def initial(self, batch_size: int) -> State:
        """Initial state: the world model's with ``crspp_initial="world_model"`` (see the class).

        :param batch_size: N.
        :return: ``{"deter": (N, D), "stoch": (N, S, C), "logits": (N, S, C)}``.
        """
        source = self.__dict__.get("_initial_model")
        if source is not None and self.preset.crspp_initial == "world_model":
            return source.initial(batch_size)
        return super().initial(batch_size)

    def _transition(self, stoch: torch.Tensor, deter: torch.Tensor) -> torch.Tensor:
        """``h_t = GRU(SiLU(LN(W_s s_{t-1})), h_{t-1})``."""
        return self.gru(self.img_in(stoch.flatten(-2)), deter)

    def _step_transition(
        self, stoch: torch.Tensor, deter: torch.Tensor, step_input: torch.Tensor | None
    ) -> torch.Tensor:
        return self._transition(stoch, deter)  # action-free: no per-step input

    # ------------------------------------------------------------------ public API
    def img_step(self, state: Mapping[str, torch.Tensor], sample: bool = True) -> State:
        """One action-free prior step ``p_phi(s_t | s_{t-1})`` (eq. 5's transition prior).

        :param state: previous state with ``deter (N, D)`` and ``stoch (N, S, C)``.
        :param sample: draw ``stoch`` (True) or take the mode (False); straight-through either way.
        :return: prior state ``{"deter", "stoch", "logits"}`` of ``(N, ...)`` tensors.
        """
        deter = self._transition(state["stoch"], state["deter"])
        logits = self.prior_logits(deter)
        return {"deter": deter, "stoch": self._sample(logits, sample), "logits": logits}

    def obs_step(
        self,
        state: Mapping[str, torch.Tensor] | None,
        embed: torch.Tensor,
        is_first: torch.Tensor | None = None,
        sample: bool = True,
    ) -> tuple[State, State]:
        """One filtering step: prior from the previous state, posterior with ``embed``.

        As the world model's ``RSSM.obs_step``: where ``is_first`` is set, the previous state is
        replaced by :meth:`initial` before the transition.

        :param state: previous state (``(N, ...)``; ``deter`` and ``stoch`` needed) or ``None``.
        :param embed: ``(N, E)`` embedding of ``o_t`` (the world model's encoder output).
        :param is_first: ``(N,)`` reset flags (bool or 0/1 float), or ``None``.
        :param sample: sample the latents (True) or take their modes (False).
        :return: ``(post, prior)``; ``post["deter"] is prior["deter"]``.
        """
        state = self._reset_state(state, embed.shape[0], is_first)
        prior = self.img_step(state, sample)
        logits = self._posterior_logits(prior["deter"], self.obs_out_embed(embed))
        post = {"deter": prior["deter"], "stoch": self._sample(logits, sample), "logits": logits}
        return post, prior

    def observe(
        self,
        embed: torch.Tensor,
        is_first: torch.Tensor,
        state: Mapping[str, torch.Tensor] | None = None,
        sample: bool = True,
        compiled: bool = False,
    ) -> tuple[State, State]:
        """Filter whole sequences: :meth:`obs_step` over ``t = 0 .. T-1``.

        The embedding projection runs once for all steps before the loop and the prior logits
        once for all steps after it; the loop runs only the GRU and the posterior head. (The
        prior's ``stoch`` sample is drawn after the loop: it is never fed back while filtering.)

        :param embed: ``(B, T, E)`` embeddings of ``o_0 .. o_{T-1}``.
        :param is_first: ``(B, T)`` reset flags.
        :param state: state before ``t = 0`` (``(B, ...)``), or ``None`` for the initial state.
        :param sample: sample the latents (True, training) or take their modes.
        :param compiled: run the time loop in ``torch.compile`` blocks (as ``RSSM.observe``).
        :return: ``(post, prior)`` dicts of ``(B, T, ...)`` tensors.
        """
        batch, length = embed.shape[:2]
        if is_first.shape != (batch, length):
            raise ValueError(
                f"embed {tuple(embed.shape)} and is_first {tuple(is_first.shape)} must share (B, T)"
            )
        return self._filter(embed, is_first.to(torch.bool), state, sample, None, compiled)

    def imagine(
        self, start: Mapping[str, torch.Tensor], horizon: int, sample: bool = True, compiled: bool = False
    ) -> State:
        """Preference rollout: ``horizon`` action-free prior steps from ``start`` (eq. 7-8).

        ``s_hat_0 = start`` (typically the CRSPP posterior of each replayed row, flattened), then
        ``s_hat_{tau+1} ~ p_phi(s | s_hat_tau)``. The layout matches the world model's imagined
        trajectory of :func:`sb3_raif.raif.behavior.imagine` (time-major, start included), so
        ``cos(traj_feat[tau], sg(get_feat(pref)[tau]))`` pairs the same ``tau``. Gradients are left
        alone: the behaviour caller runs this under ``torch.no_grad()`` or
        :func:`~sb3_raif.common.networks.frozen` and detaches the result (``sg(s_hat)``).

        :param start: start states ``{"deter": (N, D), "stoch": (N, S, C), "logits": (N, S, C)}``.
        :param horizon: H >= 0.
        :param sample: sample the prior latents (True, as eq. 8's ``s_hat ~ p_phi``) or take modes.
        :param compiled: run the rollout through ``torch.compile`` (training batches with
            ``compile_networks``, docs/speed.md; sampled latents then use Inductor's random
            numbers).
        :return: ``{"deter": (H+1, N, D), "stoch": (H+1, N, S, C), "logits": (H+1, N, S, C)}``.
        """
        if horizon < 0:
            raise ValueError(f"horizon must be >= 0, got {horizon}")
        if start["deter"].dim() != 2:
            raise ValueError(
                f"start states must be flattened to (N, ...), got deter {tuple(start['deter'].shape)}"
            )
        rollout = self._compiled_fn("_rollout") if compiled else self._rollout
        return rollout({key: start[key] for key in ("deter", "stoch", "logits")}, horizon, sample)

    def _rollout(self, start: Mapping[str, torch.Tensor], horizon: int, sample: bool) -> State:
        """The loop of :meth:`imagine`."""
        keys = ("deter", "stoch", "logits")
        out: dict[str, list[torch.Tensor]] = {key: [start[key]] for key in keys}
        state: Mapping[str, torch.Tensor] = start
        for _ in range(horizon):
            state = self.img_step(state, sample)
            for key in keys:
                out[key].append(state[key])
        return {key: torch.stack(out[key]) for key in keys}

    def preferred_feat(self, embed: torch.Tensor, is_first: torch.Tensor) -> torch.Tensor:
        """Features of the posterior *mode* of observed sequences (goal images, Figure 3).

        Decode them with the world model's decoder (``world_model.decoder(feat)``) to render the
        preferred states. Gradients are not switched off here; wrap in ``torch.no_grad()`` for
        rendering.

        :param embed: ``(B, T, E)`` world-model encoder embeddings.
        :param is_first: ``(B, T)`` reset flags.
        :return: ``(B, T, F)``, ``F = WorldModel.feat_dim``.
        """
        post, _ = self.observe(embed, is_first, sample=False)
        return self.get_feat(post)

    # ------------------------------------------------------------------ loss
    def loss(
        self,
        embed: torch.Tensor,
        is_first: torch.Tensor,
        wm_post: Mapping[str, torch.Tensor],
        rho: torch.Tensor,
        state: Mapping[str, torch.Tensor] | None = None,
        compiled: bool = False,
    ) -> tuple[torch.Tensor, State, dict[str, float]]:
        """CRSPP loss of one ``B x T`` batch (eq. 5).

        ``loss = KL_term + contrast_term`` with

        * ``KL_term = mean_{B,T}([rho_t > 0] KLbal_t)``: the balanced KL with free bits (dyn
          ``preset.kl_dyn`` with sg(posterior), rep ``preset.kl_rep`` with sg(prior), each clipped
          at ``preset.free_bits`` per step, as the world model), kept on the ``rho_t > 0`` steps
          (eq. 5's ``max(0, sgn rho_t)``) and averaged over all ``B x T`` steps, as eq. 5 and the
          authors' code; 0 when the batch has no positive step. With
          ``preset.crspp_kl_average="positive"`` the sum is divided by ``max(1, #{rho_t > 0})``
          instead: a scale that does not swing with the positive fraction of a batch, but in a
          batch of 5 % positive steps about 20x the paper's weight, and a single positive step
          then pulls the shared encoder as hard as a whole batch.
        * ``contrast_term = -contrast_scale * mean_{B,T}(rho_t * cos(feat(s_hat_t), sg(feat(s_t))))``
          over all steps (``rho_t = 0`` steps contribute nothing); ``s_hat_t`` the CRSPP posterior
          sample, ``s_t`` the world-model posterior sample. ``wm_post`` is detached here, so no
          gradient reaches the world model through this term.

        :param embed: ``(B, T, E)`` world-model encoder embeddings (gradients may flow into the
            shared encoder).
        :param is_first: ``(B, T)`` reset flags.
        :param wm_post: world-model posterior ``(B, T, ...)`` with ``deter``, ``stoch`` and
            ``logits`` (needed by ``crspp_target="expected"`` and ``"mode"``; the agreement metric falls back
            to the classes of ``stoch`` without them).
        :param rho: ``(B, T)`` preference rates in ``[-1, 1]`` (``rho_t`` belongs to ``o_t``).
        :param state: CRSPP state before ``t = 0``, or ``None``.
        :param compiled: filter through ``torch.compile`` blocks (see ``observe``).
        :return: ``(loss, post, metrics)``: scalar loss; CRSPP posterior states ``(B, T, ...)``
            (attached; detach them as imagination starts); float metrics ``crspp/kl`` (the KL
            term), ``crspp/contrast`` (the contrast term), ``crspp/loss``,
            ``crspp/similarity_pos`` / ``crspp/similarity_neg`` (mean cosine on ``rho > 0`` /
            ``rho < 0`` steps, nan if none), ``crspp/positive_fraction``, ``crspp/kl_raw`` (mean
            unclipped ``KL(q || p)`` on positive steps, nan if none), ``crspp/stoch_agreement``
            (fraction of the ``S`` categoricals, over all steps, whose most likely class is the
            world model's: ``1 / C`` by chance; goal images decode these modes, so they need it
            high, docs/pictures.md).
        """
        p = self.preset
        rho = rho.to(embed.dtype)
        if rho.shape != is_first.shape:
            raise ValueError(f"rho {tuple(rho.shape)} and is_first {tuple(is_first.shape)} must be (B, T)")
        post, prior = self.observe(embed, is_first, state, compiled=compiled)
        # KL term of eq. 5, only where max(0, sgn rho_t) = 1.
        kl_step, kl_raw = balanced_kl_per_step(
            post["logits"], prior["logits"], self.unimix, p.free_bits, p.kl_dyn, p.kl_rep
        )
        pos = (rho > 0).to(embed.dtype)
        neg = (rho < 0).to(embed.dtype)
        n_pos = pos.sum()
        # Eq. 5 is a per-step loss averaged over B x T (the authors' code too); "positive" divides
        # by the number of rho > 0 steps instead (about 20x stronger at 5 % positive steps).
        count = n_pos.clamp(min=1.0) if p.crspp_kl_average == "positive" else rho.numel()
        kl_term = (kl_step * pos).sum() / count
        # Contrast term of eq. 5: cos(s_hat_t, sg(s_t)) over concat(deter, flat one-hot stoch),
        # with the sampled s_t, the exact expectation over it ("expected") or its modes ("mode").
        if p.crspp_target == "expected":
            probs = unimix_probs(wm_post["logits"].detach(), self.unimix)
            cos = expected_cosine_to_sample(self.get_feat(post), wm_post["deter"].detach(), probs)
        else:
            stoch = wm_post["stoch"].detach()
            if p.crspp_target == "mode":
                stoch = torch.nn.functional.one_hot(wm_post["logits"].detach().argmax(-1), stoch.shape[-1])
            wm_feat = torch.cat([wm_post["deter"].detach(), stoch.to(embed.dtype).flatten(-2)], dim=-1)
            cos = cosine_to_target(self.get_feat(post), wm_feat)  # (B, T)
        contrast_term = -p.contrast_scale * (rho * cos).mean()
        loss = kl_term + contrast_term
        with torch.no_grad():
            cos_sg = cos.detach()
            # 0 / 0 = nan when a batch has no step of that sign (no host sync needed).
            terms = {
                "kl": kl_term.detach(),
                "contrast": contrast_term.detach(),
                "loss": loss.detach(),
                "similarity_pos": (cos_sg * pos).sum() / n_pos,
                "similarity_neg": (cos_sg * neg).sum() / neg.sum(),
                "positive_fraction": pos.mean(),
                "kl_raw": (kl_raw * pos).sum() / n_pos,
                "stoch_agreement": class_agreement(post, wm_post),
            }
        metrics = tensors_to_floats({f"crspp/{k}": v for k, v in terms.items()})
        return loss, post, metrics
