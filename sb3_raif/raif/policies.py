"""The R-AIF policy: world model, actor and critic, their optimisers, and recurrent acting.

Policy aliases (``RAIF("MultiCamPolicy", env)``):

* ``MultiCamPolicy``: a Dict of camera images (concatenated along channels before the encoder) with
  optional vector entries; a single image Box is taken as one camera.
* ``CnnPolicy``: one image Box.
* ``MlpPolicy``: one vector Box.

Acting is recurrent: the policy keeps the RSSM state ``(deter, stoch)`` and the previous action per
env, as :meth:`predict` returns and takes them (the way ``RecurrentPPO`` passes its LSTM states).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule

from sb3_raif.common.buffers import SequenceSamples
from sb3_raif.common.networks import WEIGHT_INITS, CompiledMethods, MultiDecoder, init_trunc_normal_
from sb3_raif.common.performance import flush_denormals, isolate_inductor_cache, resolve_precision
from sb3_raif.common.presets import Preset, get_preset
from sb3_raif.raif.behavior import Behavior, Critic
from sb3_raif.raif.preference import cosine_to_target
from sb3_raif.raif.world_model import (
    WorldModel,
    detach_states,
    every_kth_step,
    flatten_states,
    observation_shapes_from_space,
    reconstruction_loss,
    tensors_to_floats,
)

#: Metrics that are nan by design when a batch has no step to measure them on (no rho > 0 or
#: rho < 0 step); every other loss, term or gradient norm must be finite for an update to be taken.
NOT_MEASURED = frozenset({"crspp/similarity_pos", "crspp/similarity_neg", "crspp/kl_raw"})

#: What the actor is fed when acting with samples (``RAIFPolicy(acting_latent=...)``).
ACTING_LATENTS = ("sample", "mode")


def nonfinite_terms(metrics: dict[str, float]) -> list[str]:
    """Names of the non-finite losses, terms and gradient norms among an update's ``metrics``."""
    return sorted(k for k, v in metrics.items() if k not in NOT_MEASURED and not math.isfinite(v))


class RAIFState(NamedTuple):
    """Recurrent state of the acting policy, one row per env (numpy, as ``predict`` returns it).

    :param deter: GRU state ``(n_envs, deter)``
    :param stoch: one-hot latent ``(n_envs, stoch, classes)``
    :param action: previous action in ``[-1, 1]`` ``(n_envs, action_dim)``
    """

    deter: np.ndarray
    stoch: np.ndarray
    action: np.ndarray


class RAIFPolicy(CompiledMethods, BasePolicy):
    """World model (RSSM), actor and critic of R-AIF, with the optimisers that train them.

    :param observation_space: observation space (images CHW uint8, as SB3's ``VecTransposeImage`` gives)
    :param action_space: a Box action space
    :param lr_schedule: world-model learning rate schedule (SB3's ``learning_rate``)
    :param preset: size preset name (``debug``, ``tiny``, ``small``, ``medium``, ``large``) or a Preset;
        it also holds the actor/critic learning rates, Adam epsilons and gradient clips
    :param use_crspp: build the CRSPP prior preference model (eq. 5) and its similarity term in G
    :param use_ig: build the information-gain ensemble (eq. 12-13) and its ``-IG`` term in G
    :param use_actor_refresh: add the actor-refresh imitation term to the actor loss (eq. 10)
    :param precision: ``"auto"`` (bfloat16 autocast of the conv encoder and decoder where the device
        runs bf16 natively: CPUs with AVX512-BF16/AMX, CUDA from Ampere on), ``"float32"`` or
        ``"bfloat16"``; recurrent scans, heads, losses and acting stay float32
        (:mod:`sb3_raif.common.performance`)
    :param fused_kernels: the information gain in imagination runs chunked and fused, with its noise
        drawn on all CPU threads, and Adam runs its fused kernel (unless ``optimizer_kwargs`` set
        ``fused`` or ``foreach``); ``False`` runs the reference path. Same function either way
        (tested)
    :param compile_networks: ``torch.compile`` the training update: conv encoder and decoder, the
        recurrent scans of the world model and CRSPP (blocks of
        :data:`~sb3_raif.raif.world_model.FILTER_BLOCK` steps), the preference rollout, the
        imagination rollout, the behaviour losses and, with ``fused_kernels``, the
        information-gain chunk kernels (the first update compiles for minutes with an empty
        Inductor cache; needs a C++ compiler on CPU), and the acting step of :meth:`act` (one
        graph per batch size and ``deterministic`` / latent setting, compiled on the first
        ``predict``; about 0.6 of the eager step's latency on a 2-core CPU, docs/speed.md)
    :param acting_latent: what ``predict(deterministic=False)`` (and so training's data collection)
        feeds the actor: ``"sample"`` draws the posterior latent ``s_t ~ q(s_t | h_t, o_t)`` at each
        step (the authors' code and DreamerV3); ``"mode"`` takes its most likely value and keeps
        the sampled action, so exploration comes from the actor alone (the notes page
        ``docs/notes/plateau.md`` measures both). ``deterministic=True`` takes both modes either way
    :param preference_decoder: also train an auxiliary decoder from ``sg`` of CRSPP's posterior
        features to the observation (the paper's Discussion: it makes the preferred observations
        of Figure 3 clear), on the replayed rows, with an optimiser and gradient clip of its own and
        no gradient into CRSPP, the world model or the behaviour, so the agent learns exactly as
        without it. :meth:`~sb3_raif.raif.raif.RAIF.preferred_images` and the goal-image pictures
        decode through it when it is there. ``None`` (the default): on where CRSPP is; ``True``
        needs ``use_crspp``. It costs one decoder forward and backward per update on
        ``1 / preference_decoder_stride`` of the replayed rows (docs/speed.md)
    :param preference_decoder_stride: the auxiliary decoder trains on every k-th step of each
        replayed sequence (steps ``0, k, 2k, ...``), so its cost is about ``1 / k`` of a decoder
        pass over the batch; neighbouring frames of a sequence are nearly the same picture, so it
        sees almost the same scenes. ``1`` trains it on every row
    :param weight_init: ``"torch"`` (the default): PyTorch's layer initialisers (uniform within
        ``1 / sqrt(fan_in)``, biases too); ``"trunc_normal"``: the authors' (DreamerV3's), a normal
        cut at two standard deviations with variance ``1 / fan_avg`` for every dense and conv layer
        and the IG members, zero biases (docs/raif.md, the departures). The outputs that start at
        zero (reward head, critic) start at zero either way
    :param optimizer_class: optimiser class (Adam)
    :param optimizer_kwargs: extra optimiser arguments
    :param preset_overrides: any :class:`~sb3_raif.common.presets.Preset` field, e.g. ``deter=256``
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        preset: str | Preset = "tiny",
        use_crspp: bool = True,
        use_ig: bool = True,
        use_actor_refresh: bool = True,
        precision: str = "auto",
        fused_kernels: bool = True,
        compile_networks: bool = False,
        acting_latent: str = "sample",
        preference_decoder: bool | None = None,
        preference_decoder_stride: int = 4,
        weight_init: str = "torch",
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        **preset_overrides: Any,
    ):
        if not isinstance(action_space, spaces.Box):
            raise ValueError(
                f"RAIF needs a continuous Box action space, got {action_space}; discrete actions are not "
                "supported (wrap the env to expose a Box action space)"
            )
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=False,
            squash_output=True,
        )
        self._check_observation_space(observation_space)
        if acting_latent not in ACTING_LATENTS:
            raise ValueError(f"acting_latent must be one of {ACTING_LATENTS}, got {acting_latent!r}")
        self.acting_latent = acting_latent
        if preference_decoder is None:
            preference_decoder = use_crspp
        if preference_decoder and not use_crspp:
            raise ValueError("preference_decoder=True decodes CRSPP's states: it needs use_crspp=True")
        self.use_preference_decoder = bool(preference_decoder)
        stride = preference_decoder_stride
        if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
            raise ValueError(f"preference_decoder_stride must be an int >= 1, got {stride!r}")
        self.preference_decoder_stride = preference_decoder_stride
        if weight_init not in WEIGHT_INITS:
            raise ValueError(f"weight_init must be one of {WEIGHT_INITS}, got {weight_init!r}")
        self.weight_init = weight_init
        self.preset = get_preset(preset, **preset_overrides)
        self.use_crspp, self.use_ig, self.use_actor_refresh = use_crspp, use_ig, use_actor_refresh
        resolve_precision(precision, th.device("cpu"))  # validates the name now; resolved per device later
        self.precision = precision
        self.fused_kernels = bool(fused_kernels)
        self.compile_networks = bool(compile_networks)
        if self.compile_networks:
            isolate_inductor_cache()  # before the first graph compiles
        #: run the update steps with denormals flushed to zero (set by ``RAIF(tune_cpu=True)`` on CPU)
        self.flush_denormals = False
        #: the non-finite terms that made the last update step skip its optimiser steps ([] if none)
        self.skipped_terms: list[str] = []
        self.action_dim = int(np.prod(action_space.shape))
        self._build(lr_schedule)

    # Aliases narrow this in their own check.
    def _check_observation_space(self, observation_space: spaces.Space) -> None:
        observation_shapes_from_space(observation_space)

    def _build(self, lr_schedule: Schedule) -> None:
        p = self.preset
        shapes = observation_shapes_from_space(self.observation_space)
        self.world_model = WorldModel(shapes, self.action_dim, p)
        self.behavior: Behavior = self._make_behavior()
        # A switched-off part is not built at all: no parameters, no compute, no loss term.
        from sb3_raif.raif.info_gain import InfoGainEnsemble
        from sb3_raif.raif.preference import CRSPP

        self.crspp = (
            CRSPP(self.world_model.encoder.out_dim, p, initial_model=self.world_model.rssm)
            if self.use_crspp
            else None
        )
        self.info_gain = (
            InfoGainEnsemble(
                self.world_model.feat_dim,
                self.action_dim,
                p.stoch * p.classes,
                p,
                min_std=p.ig_min_std,
                max_std=p.ig_max_std,
                debias=p.ig_debias,
                mean_act=p.ig_mean_act,
            )
            if self.use_ig
            else None
        )
        if self.weight_init == "trunc_normal":
            self._init_trunc_normal()
        kwargs = dict(self.optimizer_kwargs or {})
        if (
            self.fused_kernels
            and issubclass(self.optimizer_class, (th.optim.Adam, th.optim.AdamW))
            and not {"fused", "foreach"} & kwargs.keys()
        ):
            # One fused kernel per parameter group instead of a loop of small ops per tensor
            # (about 4x faster on CPU, docs/speed.md). Same update rule.
            kwargs["fused"] = True
        # World model and CRSPP share the encoder (section 3.2 of the paper), hence one optimiser.
        model_params = list(self.world_model.parameters())
        if self.crspp is not None:
            model_params += list(self.crspp.parameters())
        optimizer: Any = self.optimizer_class  # Adam-like: takes lr and eps
        self.world_model_optimizer = optimizer(model_params, lr=lr_schedule(1), eps=p.model_eps, **kwargs)
        self.info_gain_optimizer = (
            optimizer(self.info_gain.parameters(), lr=p.ig_lr, eps=p.ig_eps, **kwargs)
            if self.info_gain is not None
            else None
        )
        self.actor_optimizer = optimizer(
            self.behavior.actor_parameters(), lr=p.actor_lr, eps=p.actor_eps, **kwargs
        )
        self.critic_optimizer = optimizer(
            self.behavior.critic_parameters(), lr=p.critic_lr, eps=p.critic_eps, **kwargs
        )
        self.preference_decoder: MultiDecoder | None = None
        self.preference_decoder_optimizer: th.optim.Optimizer | None = None
        if self.use_preference_decoder:
            # Built last, from a forked random state: the agent's modules start as without it, and
            # the draws after setup (sampling, noise) are the same too.
            with th.random.fork_rng(devices=[]):
                self.preference_decoder = MultiDecoder(
                    self.world_model.feat_dim, *_decoder_shapes(self.world_model), p
                )
                if self.weight_init == "trunc_normal":
                    init_trunc_normal_(self.preference_decoder)
            self.preference_decoder_optimizer = optimizer(
                self.preference_decoder.parameters(), lr=lr_schedule(1), eps=p.model_eps, **kwargs
            )

    def _init_trunc_normal(self) -> None:
        """``weight_init="trunc_normal"``: every built part as the authors' code initialises it."""
        for part in (self.world_model, self.behavior, self.crspp):
            if part is not None:
                init_trunc_normal_(part)
        if self.info_gain is not None:
            self.info_gain.init_trunc_normal_()
        for module in self.modules():
            if isinstance(module, Critic):  # its slow copy starts as the critic, as before
                module.slow.load_state_dict(module.net.state_dict())

    def _make_behavior(self) -> Any:
        """The actor and the critic (imagination actor-critic, eq. 6-10); a policy that learns its
        behaviour otherwise builds its own (it needs ``actor``, ``actor_parameters()`` and
        ``critic_parameters()``)."""
        return Behavior(self.preset, feat_dim=self.world_model.feat_dim, action_dim=self.action_dim)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            preset=self.preset,
            use_crspp=self.use_crspp,
            use_ig=self.use_ig,
            use_actor_refresh=self.use_actor_refresh,
            precision=self.precision,
            fused_kernels=self.fused_kernels,
            compile_networks=self.compile_networks,
            acting_latent=self.acting_latent,
            preference_decoder=self.use_preference_decoder,
            preference_decoder_stride=self.preference_decoder_stride,
            weight_init=self.weight_init,
        )
        return data

    def optimizer_names(self) -> list[str]:
        """Attribute names of the optimisers this policy holds (for saving)."""
        names = ["world_model_optimizer", "actor_optimizer", "critic_optimizer"]
        names += ["info_gain_optimizer"] if self.info_gain_optimizer is not None else []
        return names + (["preference_decoder_optimizer"] if self.preference_decoder is not None else [])

    # -------------------------------------------------------------- training
    def _model_parameters(self) -> list[th.nn.Parameter]:
        return [p for group in self.world_model_optimizer.param_groups for p in group["params"]]

    def train_world_model(self, samples: SequenceSamples) -> tuple[dict[str, th.Tensor], dict[str, float]]:
        """One step of world model (eq. 4), CRSPP (eq. 5) and IG ensemble (eq. 12) on a ``B x T`` batch.

        :return: the detached start states for imagination (the world-model posterior; with CRSPP also
            its posterior under ``pref_*`` keys) and the metrics
        """
        with flush_denormals(self.flush_denormals):
            return self._train_world_model(samples)

    def prepare_world_model(self) -> None:
        """Set the world model's conv precision and compiled paths from the policy's settings."""
        depth = self.preset.cnn_depth if self.world_model.image_keys else None
        self.world_model.conv_dtype = resolve_precision(self.precision, self.device, depth)
        self.world_model.use_compiled(self.compile_networks)

    def _train_world_model(self, samples: SequenceSamples) -> tuple[dict[str, th.Tensor], dict[str, float]]:
        p = self.preset
        self.prepare_world_model()
        out: dict[str, th.Tensor] = {}
        loss, post, metrics = self.world_model.loss(samples, embed_out=out)
        starts = detach_states(post)
        pref_feat: th.Tensor | None = None
        if self.crspp is not None:
            crspp_loss, pref_post, crspp_metrics = self.crspp.loss(
                out["embed"], samples.is_first, post, samples.extras["rho"], compiled=self.compile_networks
            )
            loss = loss + crspp_loss
            metrics.update(crspp_metrics)
            starts.update({f"pref_{k}": v.detach() for k, v in pref_post.items()})
            if self.preference_decoder is not None:
                pref_feat = self.crspp.get_feat(pref_post).detach()
        self.world_model_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = th.nn.utils.clip_grad_norm_(self._model_parameters(), p.model_clip)
        metrics["world_model/grad_norm"] = float(norm)
        optimizers = [self.world_model_optimizer]
        if self.info_gain is not None:
            assert self.info_gain_optimizer is not None
            # The ensemble learns from the detached posterior: its step does not depend on the
            # world model's, so both are checked before either is taken.
            ig_loss, ig_metrics = self.info_gain.loss(
                *self.info_gain.training_batch(starts, samples.action, samples.is_first)
            )
            self.info_gain_optimizer.zero_grad(set_to_none=True)
            ig_loss.backward()
            ig_norm = th.nn.utils.clip_grad_norm_(self.info_gain.parameters(), p.ig_clip)
            metrics.update(ig_metrics)
            metrics["ig/grad_norm"] = float(ig_norm)
            optimizers.append(self.info_gain_optimizer)
        stepped = self._step_if_finite(optimizers, metrics)
        if pref_feat is not None and stepped:
            # After the agent's steps and their check, so a bad decoder step can never skip the
            # agent's, and after the world model's graph is freed (lower peak memory); a skipped
            # update leaves the decoder as it was too.
            self._step_preference_decoder(pref_feat, out, metrics)
        return starts, metrics

    def _preference_decoder_loss(
        self, pref_feat: th.Tensor, inputs: dict[str, th.Tensor]
    ) -> tuple[th.Tensor, dict[str, float]]:
        """The auxiliary decoder's reconstruction loss from ``sg`` CRSPP features ``(B, T, F)``: the
        world model's own terms (:func:`~sb3_raif.raif.world_model.reconstruction_loss`), on the
        targets :meth:`WorldModel.loss` converted (``inputs``), on every
        ``preference_decoder_stride``-th step of each sequence."""
        assert self.preference_decoder is not None
        decoder = self.preference_decoder
        steps = every_kth_step(
            pref_feat, inputs.get("images"), inputs.get("vectors"), self.preference_decoder_stride
        )
        loss, terms = reconstruction_loss(
            decoder.decode_images,
            decoder.decode_vectors,
            *steps,
            self.preset,
            self.world_model.conv_dtype,
        )
        terms["loss"] = loss
        return loss, tensors_to_floats({f"preference_decoder/{k}": v for k, v in terms.items()})

    def _step_preference_decoder(
        self, pref_feat: th.Tensor, inputs: dict[str, th.Tensor], metrics: dict[str, float]
    ) -> None:
        """Step the auxiliary decoder alone (its own clip) on :meth:`_preference_decoder_loss`,
        unless its loss or gradient is non-finite; its metrics go into ``metrics``."""
        assert self.preference_decoder is not None and self.preference_decoder_optimizer is not None
        loss, decoder_metrics = self._preference_decoder_loss(pref_feat, inputs)
        metrics.update(decoder_metrics)
        self.preference_decoder_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = th.nn.utils.clip_grad_norm_(self.preference_decoder.parameters(), self.preset.model_clip)
        metrics["preference_decoder/grad_norm"] = float(norm)
        if math.isfinite(float(norm)) and math.isfinite(metrics["preference_decoder/loss"]):
            self.preference_decoder_optimizer.step()
        else:
            self.preference_decoder_optimizer.zero_grad(set_to_none=True)

    def _step_if_finite(self, optimizers: list[th.optim.Optimizer], metrics: dict[str, float]) -> bool:
        """Step ``optimizers`` unless a loss, term or gradient norm in ``metrics`` is nan or inf
        (then drop their gradients and record the terms in :attr:`skipped_terms`); return whether
        they stepped."""
        self.skipped_terms = nonfinite_terms(metrics)
        for optimizer in optimizers:
            if self.skipped_terms:
                optimizer.zero_grad(set_to_none=True)
            else:
                optimizer.step()
        return not self.skipped_terms

    def objective_fn(self, pref_start: dict[str, th.Tensor] | None):
        """G per imagined step (eq. 7): ``r_hat + cos(s, sg(s_hat)) - ig_scale * IG`` with the preset's
        ``g_*`` scales (``ig_scale``: the authors' ``1 / sqrt(stoch)`` by default; which transition
        the IG scores: :meth:`_info_gain_inputs`).

        After a call the function's ``metrics`` hold the terms' batch means (unscaled) and its
        ``terms`` each term's scaled, detached share of G, ``(H, N)`` (the terms add up to G;
        :mod:`sb3_raif.diagnostics.objective_terms` reads them)."""
        p = self.preset
        if self.crspp is None and self.info_gain is None:
            return None
        extra: dict[str, th.Tensor] = {}
        terms: dict[str, th.Tensor] = {}

        def objective(traj: dict[str, th.Tensor]) -> th.Tensor:
            g = p.g_reward * traj["reward"]
            terms["reward"] = g.detach()
            if self.crspp is not None and pref_start is not None:
                with th.no_grad():
                    # The preference rollout: CRSPP's prior rolled H steps action-free from its posterior.
                    pref = self.crspp.imagine(
                        pref_start, traj["action"].shape[0], compiled=self.compile_networks
                    )
                    target = self.crspp.get_feat(pref)[1:]
                similarity = cosine_to_target(traj["feat"][1:], target)
                g = g + p.g_similarity * similarity
                terms["similarity"] = (p.g_similarity * similarity).detach()
                extra["behavior/preference_similarity"] = similarity.detach().mean()
            if self.info_gain is not None:
                feat, action = self._info_gain_inputs(traj)
                info_gain = self.info_gain.info_gain(
                    feat, action, fused=self.fused_kernels, compiled=self.compile_networks
                )
                # The authors scale eq. 13's IG by 1 / sqrt(stoch) (preset.ig_scale); logged unscaled.
                g = g - p.g_info_gain * p.info_gain_scale * info_gain
                terms["info_gain"] = (-p.g_info_gain * p.info_gain_scale * info_gain).detach()
                extra["behavior/info_gain"] = info_gain.detach().mean()
            return g

        objective.metrics = extra  # type: ignore[attr-defined]
        objective.terms = terms  # type: ignore[attr-defined]
        return objective

    def _info_gain_inputs(self, traj: dict[str, th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
        """``(feat, action)`` ``(H, N, ...)`` of the transitions eq. 13 scores at ``tau = 1 .. H``.

        ``"leaving"`` (the authors' code: rows 1..H of their imagined ``(deter, stoch, action)``):
        the transition out of ``s_tau``, with ``a_H ~ pi(. | sg(s_H))`` drawn here, since the
        rollout takes no action at its last state; ``"entering"``: the transition into ``s_tau``,
        from ``(s_{tau-1}, a_{tau-1})``. Either way the actions stay reparameterised, so the
        actor learns to lower the IG of its own next step (eq. 10).
        """
        if self.preset.ig_transition == "entering":
            return traj["feat"][:-1], traj["action"]
        last = self.behavior.actor(traj["feat"][-1].detach()).rsample()
        return traj["feat"][1:], th.cat([traj["action"][1:], last[None]], dim=0)

    def _actor_refresh_loss(
        self, start_states: dict[str, th.Tensor], samples: SequenceSamples
    ) -> tuple[th.Tensor, th.Tensor]:
        """``-actor_refresh * w_t * log pi(a*_t | sg(s_t))`` over the replayed batch (eq. 10).

        Row ``t + 1`` of the buffer holds the action taken at ``o_t``; its weight ``w_t`` (the revised
        soft mask) sits on row ``t``. Pairs across an episode boundary carry no action and are masked.
        """
        feat = self.world_model.get_feat(start_states)[:, :-1].detach()
        replayed = samples.action[:, 1:]
        weight = samples.extras["refresh_weight"][:, :-1] * (1.0 - samples.is_first[:, 1:])
        log_prob = self.behavior.actor(feat).log_prob(replayed)
        loss = -(self.preset.actor_refresh * weight * log_prob).mean()
        return loss, weight.mean()

    def train_behavior(
        self, start_states: dict[str, th.Tensor], samples: SequenceSamples, train_actor: bool = True
    ) -> tuple[dict[str, float], dict[str, th.Tensor]]:
        """Imagine from every posterior state of the batch and step critic (and actor) (eq. 6-10).

        :param start_states: start states ``(B, T, ...)`` from :meth:`train_world_model` (detached)
        :param samples: the batch they came from (continue flags weight the starts; refresh labels)
        :param train_actor: step the actor too
        :return: metrics and the imagined trajectory
        """
        with flush_denormals(self.flush_denormals):
            return self._train_behavior(start_states, samples, train_actor)

    def _train_behavior(
        self, start_states: dict[str, th.Tensor], samples: SequenceSamples, train_actor: bool
    ) -> tuple[dict[str, float], dict[str, th.Tensor]]:
        normalizer = self.behavior.return_normalizer
        normalizer_state = {k: v.clone() for k, v in normalizer.state_dict().items()}
        flat = flatten_states(start_states)
        pref_start = {k[5:]: v for k, v in flat.items() if k.startswith("pref_")} or None
        objective = self.objective_fn(pref_start)
        frozen_modules = [m for m in (self.crspp, self.info_gain) if m is not None]
        actor_loss, critic_loss, metrics, traj = self.behavior.losses(
            self.world_model,
            {k: flat[k] for k in ("deter", "stoch", "logits")},
            objective_fn=objective,
            start_cont=samples.cont.reshape(-1),
            frozen_modules=frozen_modules,
            compiled=self.compile_networks,
        )
        extra = dict(getattr(objective, "metrics", {}))
        if self.use_actor_refresh and train_actor:
            refresh_loss, refresh_weight = self._actor_refresh_loss(start_states, samples)
            actor_loss = actor_loss + refresh_loss
            extra.update(
                {"behavior/actor_refresh_loss": refresh_loss, "behavior/refresh_weight": refresh_weight}
            )
        if not self._step_behavior(actor_loss, critic_loss, train_actor, metrics, extra):
            normalizer.load_state_dict(normalizer_state)  # keep the last good state
        return metrics, traj

    def _step_behavior(
        self,
        actor_loss: th.Tensor,
        critic_loss: th.Tensor,
        train_actor: bool,
        metrics: dict[str, float],
        extra: dict[str, Any],
    ) -> bool:
        """Backpropagate the critic loss (and the actor loss with ``train_actor``), clip each
        part's gradient and step its optimiser unless a term is non-finite; the gradient norms and
        ``extra`` go into ``metrics``. Return whether the steps were taken."""
        p = self.preset
        self.critic_optimizer.zero_grad(set_to_none=True)
        optimizers = [self.critic_optimizer]
        if train_actor:
            self.actor_optimizer.zero_grad(set_to_none=True)
            (actor_loss + critic_loss).backward()
            extra["behavior/actor_grad_norm"] = th.nn.utils.clip_grad_norm_(
                self.behavior.actor_parameters(), p.actor_clip
            )
            optimizers.append(self.actor_optimizer)
        else:
            critic_loss.backward()
        extra["behavior/critic_grad_norm"] = th.nn.utils.clip_grad_norm_(
            self.behavior.critic_parameters(), p.critic_clip
        )
        metrics.update(tensors_to_floats(extra))
        return self._step_if_finite(optimizers, metrics)

    def update_slow(self) -> None:
        """After an update whose steps were all taken: move the slow critic towards the critic."""
        self.behavior.critic.update_slow()

    def set_training_mode(self, mode: bool) -> None:
        """As SB3's, but a no-op when the policy is already in that mode.

        ``nn.Module.train`` walks every submodule (about 130 here); ``predict`` calls this on every
        step, and the walk was a third of the acting latency.
        """
        if self.training != mode:
            super().set_training_mode(mode)

    # ------------------------------------------------------------------ acting
    def initial_state(self, n_envs: int) -> RAIFState:
        """The recurrent state of ``n_envs`` fresh episodes (zeros; the RSSM resets at ``is_first``)."""
        p = self.preset
        return RAIFState(
            np.zeros((n_envs, p.deter), np.float32),
            np.zeros((n_envs, p.stoch, p.classes), np.float32),
            np.zeros((n_envs, self.action_dim), np.float32),
        )

    @th.inference_mode()
    def act(
        self,
        obs: PyTorchObs,
        state: RAIFState,
        episode_start: np.ndarray,
        deterministic: bool = False,
    ) -> tuple[th.Tensor, RAIFState]:
        """One recurrent step: filter the observation into the latent state and pick an action.

        :param obs: a batch of observations as tensors (images uint8 CHW)
        :param state: the state returned by the previous call (or :meth:`initial_state`)
        :param episode_start: ``(n,)`` bool, the observation starts a new episode (state is reset)
        :param deterministic: posterior mode and actor mode instead of samples (with
            ``acting_latent="mode"`` the posterior's mode either way)
        :return: actions in ``[-1, 1]`` and the new state
        """
        device = self.device
        deter = th.as_tensor(state.deter, device=device)
        stoch = th.as_tensor(state.stoch, device=device)
        prev_action = th.as_tensor(state.action, device=device)
        starts = np.asarray(episode_start, dtype=bool)
        sample_latent = not deterministic and self.acting_latent == "sample"
        if self.compile_networks:
            # One graph for every step: the reset always runs, masked by the flags.
            step = self._compiled_fn("_act_step")
            is_first: th.Tensor | None = th.as_tensor(starts, device=device)
        else:
            # The reset (and the initial state it computes) only runs when some env starts an episode.
            step = self._act_step
            is_first = th.as_tensor(starts, device=device) if starts.any() else None
        action, deter, stoch = step(obs, deter, stoch, prev_action, is_first, sample_latent, deterministic)
        new_state = RAIFState(
            deter.cpu().numpy(), stoch.cpu().numpy(), action.cpu().numpy().astype(np.float32)
        )
        return action, new_state

    def _act_step(
        self,
        obs: PyTorchObs,
        deter: th.Tensor,
        stoch: th.Tensor,
        prev_action: th.Tensor,
        is_first: th.Tensor | None,
        sample_latent: bool,
        deterministic: bool,
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """The tensor part of :meth:`act` (what ``compile_networks`` compiles).

        :return: the action in ``[-1, 1]`` and the posterior's ``deter`` and ``stoch``
        """
        embed = self.world_model.encode_obs(obs)
        rssm = self.world_model.rssm
        post = rssm.posterior_step(
            {"deter": deter, "stoch": stoch}, prev_action, embed, is_first, sample_latent
        )
        action = self.behavior.actor.act(rssm.get_feat(post), deterministic)
        return action, post["deter"], post["stoch"]

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: RAIFState | tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, RAIFState]:
        """Get actions and the next recurrent state (as ``RecurrentPPO``'s policy does).

        :param observation: one observation or a batch (one per env)
        :param state: the previous state; ``None`` starts fresh episodes
        :param episode_start: ``(n,)`` bool (or one bool for every observation); where true the
            state is reset. Default: true when ``state`` is None, false otherwise
        :param deterministic: use the posterior and actor modes
        :return: actions in the action space's bounds and the next state
        """
        self.set_training_mode(False)
        obs_tensor, vectorized = self.obs_to_tensor(observation)
        n = self._batch_size(obs_tensor)
        if state is None:
            state = self.initial_state(n)
            starts = (
                np.ones(n, dtype=bool) if episode_start is None else self._episode_starts(episode_start, n)
            )
        else:
            state = RAIFState(*state)
            starts = (
                np.zeros(n, dtype=bool) if episode_start is None else self._episode_starts(episode_start, n)
            )
            if state.deter.shape[0] != n:
                raise ValueError(
                    f"state is for {state.deter.shape[0]} envs but the observation batch has {n}"
                )
        action, new_state = self.act(obs_tensor, state, starts, deterministic)
        actions = self.unscale_action(action.cpu().numpy())
        assert isinstance(self.action_space, spaces.Box)
        actions = np.clip(actions, self.action_space.low, self.action_space.high)
        if not vectorized:
            actions = actions.squeeze(axis=0)
        return actions, new_state

    @staticmethod
    def _episode_starts(episode_start: Any, n: int) -> np.ndarray:
        """``episode_start`` as ``(n,)`` bool: one flag per observation, or one for all of them."""
        starts = np.asarray(episode_start, dtype=bool)
        if starts.ndim == 0:
            return np.full(n, bool(starts))
        if starts.shape != (n,):
            raise ValueError(
                f"episode_start must hold one flag per observation, shape ({n},), got shape {starts.shape}"
            )
        return starts

    @staticmethod
    def _batch_size(obs: PyTorchObs) -> int:
        if isinstance(obs, dict):
            return next(iter(obs.values())).shape[0]
        return obs.shape[0]

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        # SB3's stateless path: treat every call as an episode start.
        n = self._batch_size(observation)
        action, _ = self.act(observation, self.initial_state(n), np.ones(n, bool), deterministic)
        return action

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic)


class MultiCamPolicy(RAIFPolicy):
    """RAIF policy for a Dict of camera images (plus optional vectors), or one image Box."""

    def _check_observation_space(self, observation_space: spaces.Space) -> None:
        if isinstance(observation_space, spaces.Box) and not is_image_space(
            observation_space, check_channels=False
        ):
            raise ValueError(
                "MultiCamPolicy expects a Dict of camera images (uint8 HxWx3) or one image Box, got "
                f"{observation_space}; use MlpPolicy for vector observations"
            )
        super()._check_observation_space(observation_space)


class CnnPolicy(RAIFPolicy):
    """RAIF policy for one image Box (uint8 HxWxC)."""

    def _check_observation_space(self, observation_space: spaces.Space) -> None:
        if not (
            isinstance(observation_space, spaces.Box)
            and is_image_space(observation_space, check_channels=False)
        ):
            raise ValueError(
                f"CnnPolicy expects one uint8 image Box, got {observation_space}; use MultiCamPolicy for a "
                "Dict of cameras and MlpPolicy for vectors"
            )
        super()._check_observation_space(observation_space)


class MlpPolicy(RAIFPolicy):
    """RAIF policy for one vector Box."""

    def _check_observation_space(self, observation_space: spaces.Space) -> None:
        if not (isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1):
            raise ValueError(
                f"MlpPolicy expects a 1-D vector Box, got {observation_space}; use CnnPolicy or "
                "MultiCamPolicy for images"
            )
        super()._check_observation_space(observation_space)


def _decoder_shapes(world_model: WorldModel) -> tuple[dict[str, tuple[int, ...]], dict[str, int]]:
    """The world model's ``(image_shapes, vector_dims)``: what its decoder, and so the auxiliary
    preference decoder, predicts."""
    shapes = world_model.observation_shapes
    images: dict[str, tuple[int, ...]] = {k: v for k, v in shapes.items() if len(v) == 3}
    return images, {k: int(v[0]) for k, v in shapes.items() if len(v) == 1}
