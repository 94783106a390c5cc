"""The R-AIF generative world model: a DreamerV3 RSSM with discrete latents (eq. 3-4).

States are dicts of tensors with any leading dimensions ``(...)``:

* ``"deter"``  ``(..., D)``: the GRU state ``h_t`` (deterministic path, eq. 3);
* ``"stoch"``  ``(..., S, C)``: one-hot sample of the ``S`` categoricals of ``C`` classes, with
  straight-through gradients (``s_t`` of the paper);
* ``"logits"`` ``(..., S, C)``: *raw* logits of that categorical; the 1 % uniform mix is applied by
  :class:`~sb3_raif.common.distributions.OneHotDist` and
  :func:`~sb3_raif.common.distributions.kl_categorical`, never stored.

The model feature is ``get_feat(state) = concat(deter, flat(stoch))`` (``D + S * C``), the input
of the decoder, the reward / continue heads, the actor and the critic.

Time convention (the replay buffer's row format, :class:`~sb3_raif.common.buffers.SequenceSamples`):
row ``t`` holds ``o_t``, the action ``a_{t-1}`` that led to it, ``r_t`` and ``cont_t``. The RSSM
therefore consumes ``samples.action[:, t]`` as the *previous* action of step ``t``:
``h_t = f(h_{t-1}, s_{t-1}, a_{t-1})``, prior ``p(s_t | h_t)``, posterior ``q(s_t | h_t, o_t)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import nn

from sb3_raif.common.buffers import SequenceSamples
from sb3_raif.common.distributions import (
    OneHotDist,
    TwoHotDist,
    kl_categorical,
    make_bins,
    onehot_from_index,
    straight_through,
    symlog,
)
from sb3_raif.common.networks import MLP, CompiledMethods, LayerNormGRUCell, MultiDecoder, MultiEncoder
from sb3_raif.common.performance import autocast
from sb3_raif.common.presets import Preset, get_preset

__all__ = [
    "IMAGE_KEY",
    "RSSM",
    "VECTOR_KEY",
    "WorldModel",
    "detach_states",
    "flatten_states",
    "observation_shapes_from_space",
    "sample_onehot",
    "tensors_to_floats",
]

#: Key of a single-camera ``Box`` image observation.
IMAGE_KEY = "image"
#: Key of a ``Box`` vector observation.
VECTOR_KEY = "vector"

State = dict[str, torch.Tensor]


# ----------------------------------------------------------------------------------------------
# state helpers
# ----------------------------------------------------------------------------------------------
def flatten_states(states: Mapping[str, torch.Tensor], dims: int = 2) -> State:
    """Fold the first ``dims`` leading dimensions into one, e.g. ``(B, T, ...) -> (B*T, ...)``.

    :param states: RSSM state dict (``deter``, ``stoch``, ``logits``, or any subset).
    :param dims: number of leading dimensions to merge.
    """
    out = {}
    for key, value in states.items():
        out[key] = value.reshape(-1, *value.shape[dims:])
    return out


def detach_states(states: Mapping[str, torch.Tensor]) -> State:
    """``{k: v.detach()}`` of a state dict."""
    return {key: value.detach() for key, value in states.items()}


def _is_image_box(space: spaces.Space) -> bool:
    return isinstance(space, spaces.Box) and len(space.shape) == 3


def _check_image_box(key: str, space: spaces.Box) -> tuple[int, int, int]:
    if space.dtype != np.uint8:
        raise ValueError(
            f"Image observation {key!r} must be uint8 (values 0..255), got dtype {space.dtype}: an env "
            "gives H x W x C uint8 images, which SB3's VecTransposeImage turns into (C, H, W)"
        )
    c, h, w = (int(d) for d in space.shape)
    if c > 16 and w <= 16:
        raise ValueError(
            f"Image observation {key!r} looks channels-last {tuple(space.shape)}; the world model "
            "expects channels-first (C, H, W) images, as SB3's VecTransposeImage provides"
        )
    return c, h, w


def observation_shapes_from_space(space: spaces.Space) -> dict[str, tuple[int, ...]]:
    """Observation spec of the world model from a gymnasium space.

    * ``Box`` with 3 dims, uint8, channels first ``(C, H, W)``: one camera, keyed ``"image"``
      (the ``CnnPolicy`` case);
    * ``Box`` with 1 dim: a vector, keyed ``"vector"`` (``MlpPolicy``);
    * ``Dict`` of such ``Box`` spaces: the keys are kept; 3-dim uint8 spaces are cameras (all with
      the same ``H x W``, stacked along channels), 1-dim spaces are vectors (``MultiCamPolicy``).

    :param space: the observation space (after SB3's image transposition).
    :return: ``{key: (C, H, W) or (n,)}``.
    :raises ValueError: for any other space, with what is expected.
    """
    expected = (
        "expected a Box image (an env's H x W x C uint8, which SB3 transposes to C x H x W), a 1-d "
        "Box vector, or a Dict of those (cameras as H x W x C uint8, vectors as 1-d Box)"
    )
    if isinstance(space, spaces.Dict):
        if len(space.spaces) == 0:
            raise ValueError(f"Empty Dict observation space; {expected}")
        shapes: dict[str, tuple[int, ...]] = {}
        for key, sub in space.spaces.items():
            if not isinstance(sub, spaces.Box):
                raise ValueError(f"Unsupported observation {key!r} of type {type(sub).__name__}; {expected}")
            if _is_image_box(sub):
                shapes[key] = _check_image_box(key, sub)
            elif len(sub.shape) == 1:
                shapes[key] = (int(sub.shape[0]),)
            else:
                raise ValueError(f"Unsupported shape {tuple(sub.shape)} of observation {key!r}; {expected}")
        return shapes
    if isinstance(space, spaces.Box):
        if _is_image_box(space):
            return {IMAGE_KEY: _check_image_box(IMAGE_KEY, space)}
        if len(space.shape) == 1:
            return {VECTOR_KEY: (int(space.shape[0]),)}
        raise ValueError(f"Unsupported Box observation shape {tuple(space.shape)}; {expected}")
    raise ValueError(f"Unsupported observation space {type(space).__name__}; {expected}")


def sample_onehot(dist: OneHotDist) -> torch.Tensor:
    """Straight-through one-hot sample of ``dist``, drawn by inverse-CDF sampling.

    Same distribution and gradient (``onehot + probs - sg(probs)``) as ``dist.sample()``, but one
    uniform number per categorical and a cumulative sum instead of ``torch.multinomial``, which is
    ~13x faster on CPU for the ``(N * stoch, classes)`` batches of the RSSM (it was a quarter of
    the behaviour-learning time at the tiny preset).

    :param dist: the latent distribution (probabilities already unimix'd).
    :return: ``(..., S, C)`` one-hot tensor with straight-through gradients.
    """
    probs = dist.probs
    classes = probs.shape[-1]
    with torch.no_grad():
        cdf = probs.detach().reshape(-1, classes).cumsum(-1)
        u = torch.rand((cdf.shape[0], 1), dtype=cdf.dtype, device=cdf.device).mul_(cdf[:, -1:])
        # index = #{c : cdf_c < u}, the inverse CDF, by binary search (no (N, S, C) comparison)
        index = torch.searchsorted(cdf, u).clamp_(max=classes - 1)
        onehot = onehot_from_index(index.squeeze(-1), cdf).reshape(probs.shape)
    return straight_through(onehot, probs)


# ----------------------------------------------------------------------------------------------
# RSSM
# ----------------------------------------------------------------------------------------------
#: Steps of the filtering scan per ``torch.compile`` graph (``compile_networks``): longer blocks run
#: faster but take much longer to compile; 4 was the best trade (docs/speed.md has the numbers).
FILTER_BLOCK = 4


class LatentStateModel(CompiledMethods, nn.Module):
    """What the world model's RSSM and the CRSPP preference model share (eq. 3 and 5).

    Discrete latents of ``stoch x classes`` with unimix, the prior head on ``deter``
    (``logits = W_p SiLU(LN(W_o h_t))``), the posterior head on ``deter`` and the observation
    embedding (``logits = W_q SiLU(LN(W_h h_t + W_e embed_t))``, written as a sum of two bias-free
    linears so a sequence's embeddings are projected in one matmul before the time loop), the
    initial state and the feature ``concat(deter, flat(stoch))``. Subclasses add the transition.

    Initial state (``Preset.rssm_initial``): ``"learned"`` (DreamerV3) uses ``deter = tanh(w)`` with
    a learned vector ``w`` (zeros at init) and ``stoch`` = the mode of the prior at that ``deter``;
    ``"zeros"`` uses all-zero tensors.

    :param embed_dim: size E of the observation embedding.
    :param preset: sizes (``deter``, ``stoch``, ``classes``, ``rssm_units``, ``unimix``, ...).
    """

    def __init__(self, embed_dim: int, preset: Preset) -> None:
        super().__init__()
        self.preset = preset
        self.embed_dim = int(embed_dim)
        self.deter_size = preset.deter
        self.stoch = preset.stoch
        self.classes = preset.classes
        self.unimix = preset.unimix
        units, eps = preset.rssm_units, preset.norm_eps
        flat = preset.stoch * preset.classes
        self.img_out = nn.Sequential(
            nn.Linear(preset.deter, units, bias=False), nn.LayerNorm(units, eps=eps), nn.SiLU()
        )
        self.img_logits = nn.Linear(units, flat)
        self.obs_out_deter = nn.Linear(preset.deter, units, bias=False)
        self.obs_out_embed = nn.Linear(self.embed_dim, units, bias=False)
        self.obs_out_norm = nn.LayerNorm(units, eps=eps)
        self.obs_logits = nn.Linear(units, flat)
        self.learned_initial = preset.rssm_initial == "learned"
        if self.learned_initial:
            self.initial_deter = nn.Parameter(torch.zeros(preset.deter))

    @property
    def feat_size(self) -> int:
        """``deter + stoch * classes``."""
        return self.deter_size + self.stoch * self.classes

    def _logits(self, layer: nn.Linear, x: torch.Tensor) -> torch.Tensor:
        return layer(x).reshape(*x.shape[:-1], self.stoch, self.classes)

    def prior_logits(self, deter: torch.Tensor) -> torch.Tensor:
        """Prior logits ``(..., S, C)`` of ``p(s_t | h_t)`` from ``deter`` ``(..., D)``."""
        return self._logits(self.img_logits, self.img_out(deter))

    def _sample(self, logits: torch.Tensor, sample: bool = True) -> torch.Tensor:
        dist = OneHotDist(logits, self.unimix)
        return sample_onehot(dist) if sample else dist.mode()

    def _posterior_logits(self, deter: torch.Tensor, embed_proj: torch.Tensor) -> torch.Tensor:
        x = F.silu(self.obs_out_norm(self.obs_out_deter(deter) + embed_proj))
        return self._logits(self.obs_logits, x)

    def initial(self, batch_size: int) -> State:
        """Initial state for ``batch_size`` sequences (see the class docstring).

        :param batch_size: N.
        :return: ``{"deter": (N, D), "stoch": (N, S, C), "logits": (N, S, C)}``.
        """
        shape = (self.stoch, self.classes)
        if not self.learned_initial:
            ref = self.img_logits.weight
            return {
                "deter": ref.new_zeros(batch_size, self.deter_size),
                "stoch": ref.new_zeros(batch_size, *shape),
                "logits": ref.new_zeros(batch_size, *shape),
            }
        deter = torch.tanh(self.initial_deter)[None]
        logits = self.prior_logits(deter)
        stoch = OneHotDist(logits, self.unimix).mode()
        return {
            "deter": deter.expand(batch_size, -1),
            "stoch": stoch.expand(batch_size, *shape),
            "logits": logits.expand(batch_size, *shape),
        }

    def _reset_state(
        self, state: Mapping[str, torch.Tensor] | None, n: int, is_first: torch.Tensor | None
    ) -> State:
        """:meth:`initial` where ``is_first`` is set (everywhere when ``state`` is ``None``)."""
        if state is None:
            return self.initial(n)
        if is_first is None:
            return dict(state)
        initial = self.initial(n)
        first = is_first.reshape(n).to(torch.bool)
        # ``logits`` are optional in the previous state (the transition needs deter and stoch only).
        return {
            key: torch.where(first.reshape(n, *([1] * (initial[key].dim() - 1))), initial[key], state[key])
            for key in ("deter", "stoch", "logits")
            if key in state
        }

    def _step_transition(
        self, stoch: torch.Tensor, deter: torch.Tensor, step_input: torch.Tensor | None
    ) -> torch.Tensor:
        """``h_t`` from ``(s_{t-1}, h_{t-1})`` and the step's projected input (the subclass's prior path)."""
        raise NotImplementedError

    def _filter(
        self,
        embed: torch.Tensor,
        first: torch.Tensor,
        state: Mapping[str, torch.Tensor] | None,
        sample: bool,
        inputs: torch.Tensor | None,
        compiled: bool = False,
    ) -> tuple[State, State]:
        """The filtering loop of ``observe``: reset at ``first``, transition, posterior, per step.

        The embedding projection runs for the whole sequence before the loop and the prior logits
        after it (the prior's sample is never fed back while filtering), so the loop holds only the
        GRU and the posterior head. Eager, the loop is one :meth:`_filter_block` over all ``T``
        steps; ``compiled``, it runs :data:`FILTER_BLOCK` steps per call of the compiled block.

        :param embed: ``(B, T, E)`` observation embeddings
        :param first: ``(B, T)`` bool reset flags
        :param state: state before ``t = 0``, or ``None`` for the initial state
        :param sample: sample the latents or take their modes
        :param inputs: ``(B, T, U)`` per-step inputs of :meth:`_step_transition` (the projected
            actions of the world model), or ``None`` (CRSPP)
        :param compiled: run the loop through ``torch.compile`` (training batches)
        :return: ``(post, prior)`` dicts of ``(B, T, ...)`` tensors
        """
        batch, length = embed.shape[:2]
        initial = self.initial(batch)
        embed_proj = self.obs_out_embed(embed)  # (B, T, U)
        start = initial if state is None else state
        deter, stoch = start["deter"], start["stoch"]
        init_deter, init_stoch = initial["deter"], initial["stoch"]
        reset = first[:, :, None]
        block, size = self._filter_block, length
        if compiled:
            block, size = self._compiled_fn("_filter_block"), FILTER_BLOCK
            # contiguous carries: the first block's (expanded) initial state and the later blocks'
            # last-step slices would otherwise differ in strides and compile a second graph
            init_deter, init_stoch = init_deter.contiguous(), init_stoch.contiguous()
        pieces = []
        for t0 in range(0, length, size):
            steps = slice(t0, t0 + size)
            if compiled:
                deter, stoch = deter.contiguous(), stoch.contiguous()
            piece = block(
                deter,
                stoch,
                init_deter,
                init_stoch,
                reset[:, steps],
                embed_proj[:, steps],
                None if inputs is None else inputs[:, steps],
                sample,
            )
            deter, stoch = piece[0][:, -1], piece[2][:, -1]
            pieces.append(piece)
        deter_seq, logits_seq, stoch_seq = (
            parts[0] if len(parts) == 1 else torch.cat(parts, dim=1) for parts in zip(*pieces)
        )
        post = {"deter": deter_seq, "stoch": stoch_seq, "logits": logits_seq}
        prior_logits = self.prior_logits(deter_seq)
        prior = {"deter": deter_seq, "stoch": self._sample(prior_logits, sample), "logits": prior_logits}
        return post, prior

    def _filter_block(
        self,
        deter: torch.Tensor,
        stoch: torch.Tensor,
        init_deter: torch.Tensor,
        init_stoch: torch.Tensor,
        reset: torch.Tensor,
        embed_proj: torch.Tensor,
        inputs: torch.Tensor | None,
        sample: bool,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``K = reset.shape[1]`` filtering steps from ``(deter, stoch)`` (see :meth:`_filter`).

        :return: ``(deter, logits, stoch)`` of the ``K`` posterior states, ``(B, K, ...)`` each
        """
        deters, logits_list, stochs = [], [], []
        for k in range(reset.shape[1]):
            deter = torch.where(reset[:, k], init_deter, deter)
            stoch = torch.where(reset[:, k, :, None], init_stoch, stoch)
            deter = self._step_transition(stoch, deter, None if inputs is None else inputs[:, k])
            logits = self._posterior_logits(deter, embed_proj[:, k])
            stoch = self._sample(logits, sample)
            deters.append(deter)
            logits_list.append(logits)
            stochs.append(stoch)
        return torch.stack(deters, dim=1), torch.stack(logits_list, dim=1), torch.stack(stochs, dim=1)

    def get_feat(self, state: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Model feature ``concat(deter, flat(stoch))`` of shape ``(..., D + S * C)``."""
        return torch.cat([state["deter"], state["stoch"].flatten(-2)], dim=-1)


class RSSM(LatentStateModel):
    """Recurrent state-space model with ``stoch x classes`` discrete latents (DreamerV3, eq. 3).

    * transition / prior ``p(s_t | s_{t-1}, a_{t-1})``: ``x = SiLU(LN(W_s s + W_a a))``,
      ``h_t = GRU(x, h_{t-1})``, ``logits = W_p SiLU(LN(W_o h_t))``;
    * posterior ``q(s_t | h_t, o_t)``: ``logits = W_q SiLU(LN(W_h h_t + W_e embed_t))``.

    The concatenation-linears of DreamerV3 (``Linear(concat(s, a))`` and
    ``Linear(concat(h, embed))``) are written as sums of two bias-free linears, which is the same
    function; it lets :meth:`observe` project all actions and embeddings of a sequence in one
    matmul before the time loop, and compute all prior logits in one batch after it. Heads and
    initial state: :class:`LatentStateModel`.

    :param action_dim: size A of the (continuous) action.
    :param embed_dim: size E of the observation embedding.
    :param preset: sizes (``deter``, ``stoch``, ``classes``, ``rssm_units``, ``unimix``, ...).
    """

    def __init__(self, action_dim: int, embed_dim: int, preset: Preset) -> None:
        super().__init__(embed_dim, preset)
        self.action_dim = int(action_dim)
        self.action_clip = preset.action_clip
        units, eps = preset.rssm_units, preset.norm_eps
        # prior path (img_step): Linear(concat(s, a)) as a sum of two linears (see the base class)
        self.img_in_stoch = nn.Linear(preset.stoch * preset.classes, units, bias=False)
        self.img_in_action = nn.Linear(self.action_dim, units, bias=False)
        self.img_in_norm = nn.LayerNorm(units, eps=eps)
        self.gru = LayerNormGRUCell(units, preset.deter, eps)

    def _clip_action(self, action: torch.Tensor) -> torch.Tensor:
        # DreamerV3 / ref: a * sg(clip / max(clip, |a|)) keeps the scale of the RSSM input bounded.
        if self.action_clip > 0.0:
            action = action * (self.action_clip / action.abs().clamp(min=self.action_clip)).detach()
        return action

    def _transition(
        self, stoch: torch.Tensor, deter: torch.Tensor, action_proj: torch.Tensor
    ) -> torch.Tensor:
        """``h_t = GRU(SiLU(LN(W_s s + W_a a)), h_{t-1})`` with the action already projected."""
        x = self.img_in_stoch(stoch.flatten(-2)) + action_proj
        return self.gru(F.silu(self.img_in_norm(x)), deter)

    def _step_transition(
        self, stoch: torch.Tensor, deter: torch.Tensor, step_input: torch.Tensor | None
    ) -> torch.Tensor:
        assert step_input is not None  # the projected action of the step
        return self._transition(stoch, deter, step_input)

    # ------------------------------------------------------------------ public API
    def img_step(self, state: Mapping[str, torch.Tensor], action: torch.Tensor, sample: bool = True) -> State:
        """One prior step ``p(s_t | s_{t-1}, a_{t-1})`` (imagination, eq. 6).

        :param state: previous state with ``deter (N, D)`` and ``stoch (N, S, C)``.
        :param action: previous action ``(N, A)``.
        :param sample: draw ``stoch`` (True) or take the mode (False); straight-through either way.
        :return: prior state ``{"deter", "stoch", "logits"}``.
        """
        action_proj = self.img_in_action(self._clip_action(action))
        deter = self._transition(state["stoch"], state["deter"], action_proj)
        logits = self.prior_logits(deter)
        return {"deter": deter, "stoch": self._sample(logits, sample), "logits": logits}

    def _reset(
        self,
        state: Mapping[str, torch.Tensor] | None,
        action: torch.Tensor,
        is_first: torch.Tensor | None,
    ) -> tuple[State, torch.Tensor]:
        """Replace state and action by :meth:`initial` / zeros where ``is_first`` (all if no state)."""
        n = action.shape[0]
        if state is None:
            return self.initial(n), torch.zeros_like(action)
        if is_first is None:
            return dict(state), action
        first = is_first.reshape(n).to(torch.bool)
        state = self._reset_state(state, n, is_first)
        return state, action.masked_fill(first[:, None], 0.0)

    def obs_step(
        self,
        state: Mapping[str, torch.Tensor] | None,
        action: torch.Tensor,
        embed: torch.Tensor,
        is_first: torch.Tensor | None = None,
        sample: bool = True,
    ) -> tuple[State, State]:
        """One filtering step: prior from ``(state, action)``, posterior with ``embed`` (eq. 3).

        DreamerV3 semantics: where ``is_first`` is set, the previous state is replaced by
        :meth:`initial` and the previous action by zeros *before* the transition, so the result
        does not depend on what was there (episode boundaries inside a batch, and the first step
        of an episode when acting).

        :param state: previous state (``(N, ...)`` tensors; ``deter`` and ``stoch`` are needed,
            ``logits`` optional) or ``None`` for the initial state.
        :param action: previous action ``a_{t-1}`` ``(N, A)``.
        :param embed: observation embedding ``(N, E)`` of ``o_t``.
        :param is_first: ``(N,)`` flags (bool or 0/1 float), or ``None`` for no reset.
        :param sample: sample the latents (True) or take their modes (False, deterministic acting).
        :return: ``(post, prior)`` state dicts; ``post["deter"] is prior["deter"]``.
        """
        post = self.posterior_step(state, action, embed, is_first, sample)
        logits = self.prior_logits(post["deter"])
        prior = {"deter": post["deter"], "stoch": self._sample(logits, sample), "logits": logits}
        return post, prior

    def posterior_step(
        self,
        state: Mapping[str, torch.Tensor] | None,
        action: torch.Tensor,
        embed: torch.Tensor,
        is_first: torch.Tensor | None = None,
        sample: bool = True,
    ) -> State:
        """The posterior of :meth:`obs_step` without its prior head: the acting path.

        Acting needs ``q(s_t | h_t, o_t)`` only; skipping the prior's logits and sample saves a
        third of the per-step RSSM work. Arguments and reset semantics as :meth:`obs_step`.

        :return: posterior state ``{"deter", "stoch", "logits"}``.
        """
        state, action = self._reset(state, action, is_first)
        action_proj = self.img_in_action(self._clip_action(action))
        deter = self._transition(state["stoch"], state["deter"], action_proj)
        logits = self._posterior_logits(deter, self.obs_out_embed(embed))
        return {"deter": deter, "stoch": self._sample(logits, sample), "logits": logits}

    def observe(
        self,
        embed: torch.Tensor,
        action: torch.Tensor,
        is_first: torch.Tensor,
        state: Mapping[str, torch.Tensor] | None = None,
        sample: bool = True,
        compiled: bool = False,
    ) -> tuple[State, State]:
        """Filter whole sequences: :meth:`obs_step` over ``t = 0 .. T-1``.

        Equivalent to calling :meth:`obs_step` per step, but the action / embedding projections
        and the prior logits are computed for all steps at once; the loop only runs the GRU and
        the posterior. (The prior's sampled ``stoch`` is drawn after the loop: it is never fed
        back while filtering.)

        :param embed: ``(B, T, E)`` embeddings of ``o_0 .. o_{T-1}``.
        :param action: ``(B, T, A)``, row ``t`` = the action that led to ``o_t``.
        :param is_first: ``(B, T)`` reset flags.
        :param state: state before ``t = 0`` (``(B, ...)``), ``None`` for the initial state.
        :param sample: sample the latents (True, training) or take their modes.
        :param compiled: run the time loop in ``torch.compile`` blocks of :data:`FILTER_BLOCK`
            steps (training batches with ``compile_networks``; each new ``B x T`` compiles anew,
            and sampled latents use Inductor's random numbers, not eager PyTorch's).
        :return: ``(post, prior)`` dicts of ``(B, T, ...)`` tensors.
        """
        batch, length = embed.shape[:2]
        if action.shape[:2] != (batch, length) or is_first.shape != (batch, length):
            raise ValueError(
                f"embed {tuple(embed.shape)}, action {tuple(action.shape)} and is_first "
                f"{tuple(is_first.shape)} must share (B, T)"
            )
        first = is_first.to(torch.bool)
        action = action.masked_fill(first[..., None], 0.0)
        action_proj = self.img_in_action(self._clip_action(action))  # (B, T, U), one matmul
        return self._filter(embed, first, state, sample, action_proj, compiled)

    def imagine(self, action: torch.Tensor, state: Mapping[str, torch.Tensor], sample: bool = True) -> State:
        """Open-loop prior rollout with given actions (e.g. for reports / videos).

        :param action: ``(B, H, A)``, row ``t`` applied at step ``t``.
        :param state: start state ``(B, ...)``.
        :param sample: sample the prior latents, or take their modes (a deterministic picture).
        :return: prior states ``(B, H, ...)`` after each action.
        """
        out: list[State] = []
        current: Mapping[str, torch.Tensor] = state
        for t in range(action.shape[1]):
            current = self.img_step(current, action[:, t], sample)
            out.append(current)
        return {key: torch.stack([s[key] for s in out], dim=1) for key in ("deter", "stoch", "logits")}

    def entropy(self, state: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Entropy of the (unimix'd) latent distribution, summed over ``stoch``: ``(...)``."""
        return OneHotDist(state["logits"], self.unimix).entropy()

    def kl_loss(
        self,
        post: Mapping[str, torch.Tensor],
        prior: Mapping[str, torch.Tensor],
        free_bits: float | None = None,
        dyn_scale: float | None = None,
        rep_scale: float | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """KL balancing with free bits (appendix B, after DreamerV3).

        ``dyn = max(free, KL(sg(q) || p))`` trains the prior, ``rep = max(free, KL(q || sg(p)))``
        the posterior; each KL is summed over the ``stoch`` categoricals and clipped per step,
        then averaged. Loss ``= dyn_scale * mean(dyn) + rep_scale * mean(rep)``.

        :param post: posterior states (``logits (..., S, C)``).
        :param prior: prior states (``logits (..., S, C)``).
        :param free_bits: clip value (default ``preset.free_bits``, 1.0).
        :param dyn_scale: default ``preset.kl_dyn`` (0.5).
        :param rep_scale: default ``preset.kl_rep`` (0.1).
        :return: ``(loss, {"dyn": mean clipped dyn, "rep": mean clipped rep, "kl": mean raw KL})``,
            the dict entries detached.
        """
        p = self.preset
        free = p.free_bits if free_bits is None else free_bits
        dyn_scale = p.kl_dyn if dyn_scale is None else dyn_scale
        rep_scale = p.kl_rep if rep_scale is None else rep_scale
        post_logits, prior_logits = post["logits"], prior["logits"]
        dyn_raw = kl_categorical(post_logits.detach(), prior_logits, self.unimix)
        rep_raw = kl_categorical(post_logits, prior_logits.detach(), self.unimix)
        dyn = dyn_raw.clamp(min=free).mean()
        rep = rep_raw.clamp(min=free).mean()
        loss = dyn_scale * dyn + rep_scale * rep
        return loss, {"dyn": dyn.detach(), "rep": rep.detach(), "kl": dyn_raw.detach().mean()}


# ----------------------------------------------------------------------------------------------
# world model
# ----------------------------------------------------------------------------------------------
class WorldModel(CompiledMethods, nn.Module):
    """Encoder, RSSM, decoder, reward and continue heads (eq. 3-4 of the paper, appendix B).

    :param observation_shapes: ``{key: shape}``, images ``(C, H, W)`` (uint8 data), vectors
        ``(n,)``; see :func:`observation_shapes_from_space`.
    :param action_dim: size of the continuous action.
    :param preset: a :class:`~sb3_raif.common.presets.Preset` or its name.
    """

    def __init__(
        self,
        observation_shapes: Mapping[str, tuple[int, ...]],
        action_dim: int,
        preset: Preset | str = "tiny",
    ) -> None:
        super().__init__()
        preset = get_preset(preset)
        self.preset = preset
        self.observation_shapes = {k: tuple(int(d) for d in v) for k, v in observation_shapes.items()}
        if not self.observation_shapes:
            raise ValueError("observation_shapes is empty")
        image_shapes, vector_dims = {}, {}
        for key, shape in self.observation_shapes.items():
            if len(shape) == 3:
                image_shapes[key] = shape
            elif len(shape) == 1:
                vector_dims[key] = shape[0]
            else:
                raise ValueError(
                    f"Observation {key!r} has shape {shape}; expected (C, H, W) for images "
                    "or (n,) for vectors"
                )
        self.image_keys = tuple(image_shapes)
        self.vector_keys = tuple(vector_dims)
        self.action_dim = int(action_dim)
        self.encoder = MultiEncoder(image_shapes, vector_dims, preset)
        self.rssm = RSSM(self.action_dim, self.encoder.out_dim, preset)
        feat = self.rssm.feat_size
        #: model feature size ``deter + stoch * classes`` (also available as ``feat_dim``)
        self.feat_size = feat
        self.decoder = MultiDecoder(feat, image_shapes, vector_dims, preset)
        # DreamerV3: the reward head starts at 0 everywhere (zeroed output layer).
        self.reward_head = MLP(
            feat, preset.head_layers, preset.head_units, preset.reward_bins, True, norm_eps=preset.norm_eps
        )
        self.cont_head = MLP(feat, preset.head_layers, preset.head_units, 1, norm_eps=preset.norm_eps)
        self.register_buffer(
            "bins", make_bins(preset.reward_bins, preset.bins_low, preset.bins_high), persistent=False
        )
        #: autocast dtype of the encoder and the image decoder in :meth:`loss` (``None``: float32);
        #: the policy sets it from its ``precision``
        self.conv_dtype: torch.dtype | None = None

    def use_compiled(self, flag: bool) -> None:
        """Run :meth:`loss`'s encoder and image decoder through ``torch.compile`` (or stop).

        The compiled callables are kept outside the module tree and out of pickles, as those of
        :class:`~sb3_raif.common.networks.CompiledMethods`, so ``state_dict`` keys and saving are
        unchanged; with ``compile_networks`` acting compiles the encoder in the policy's own acting
        step (other batch shapes).
        """
        if flag and self._compiled is None:
            self._compiled = {
                "encoder": torch.compile(self.encoder, dynamic=False),
                "decoder": torch.compile(self.decoder.decode_images, dynamic=False),
            }
        elif not flag:
            self._compiled = None

    @property
    def feat_dim(self) -> int:
        """Alias of ``feat_size``: ``deter + stoch * classes``."""
        return self.feat_size

    # ------------------------------------------------------------------ inputs
    def preprocess(self, obs: torch.Tensor | Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Map SB3 observations to the model's keyed inputs.

        A tensor is the model's single key (``"image"`` or ``"vector"``); a dict keeps its keys
        (extra keys are ignored, missing ones are an error). Dtypes are left alone (images stay
        uint8 and are converted once inside the encoder).

        :param obs: tensor or dict of tensors with any leading dimensions.
        :return: ``{key: tensor}`` with exactly the model's keys.
        """
        keys = tuple(self.observation_shapes)
        if isinstance(obs, Mapping):
            missing = [k for k in keys if k not in obs]
            if missing:
                raise KeyError(f"Observation dict lacks keys {missing}; the model expects {list(keys)}")
            return {k: obs[k] for k in keys}
        if len(keys) != 1:
            raise TypeError(f"The model expects a dict observation with keys {list(keys)}, got a tensor")
        return {keys[0]: obs}

    def encode_obs(self, obs: torch.Tensor | Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Embedding of observations with any leading dims, e.g. ``(N, C, H, W)`` uint8 for acting.

        :return: ``(..., E)``.
        """
        out = self.encoder(self.preprocess(obs))
        assert isinstance(out, torch.Tensor)
        return out

    # ------------------------------------------------------------------ heads
    def get_feat(self, state: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Alias of :meth:`RSSM.get_feat`."""
        return self.rssm.get_feat(state)

    def reward_dist(self, feat: torch.Tensor) -> TwoHotDist:
        """Reward head ``q(r_t | s_t)``: two-hot over symlog bins, ``.mean()`` is ``(...)``."""
        bins: Any = self.bins  # a registered buffer (a Tensor)
        return TwoHotDist(self.reward_head(feat), bins)

    def cont_logits(self, feat: torch.Tensor) -> torch.Tensor:
        """Continue head: Bernoulli logit ``(...)`` of ``c_t = 1 - is_terminal``."""
        return self.cont_head(feat).squeeze(-1)

    def decode(self, state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Decoded observations of states (e.g. CRSPP goal images, Figure 3).

        :return: ``{image_key: (..., C, H, W) in [-1, 1], vector_key: (..., n)}``.
        """
        return self.decoder(self.get_feat(state))

    @staticmethod
    def images_to_uint8(images: torch.Tensor) -> torch.Tensor:
        """Decoder output in ``[-1, 1]`` space to displayable uint8 ``[0, 255]``."""
        return ((images.clamp(-1.0, 1.0) + 1.0) * 127.5).round().to(torch.uint8)

    # ------------------------------------------------------------------ loss
    def loss(
        self,
        samples: SequenceSamples,
        state: Mapping[str, torch.Tensor] | None = None,
        embed_out: dict[str, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, State, dict[str, float]]:
        """World-model loss of one ``B x T`` batch (eq. 4 with KL balancing, appendix B).

        Per step: image MSE (summed over channels and pixels, in ``[0, 1]`` pixel units as the
        authors' loss, although the decoder predicts ``[-1, 1]`` images), vector
        symlog MSE (summed over dims), reward two-hot NLL, continue BCE, and the balanced KL;
        each averaged over ``B x T`` and weighted by the preset's scales (the image and vector
        terms over the steps the decoder reconstructs: every ``preset.decoder_stride``-th).

        :param samples: batch from :class:`~sb3_raif.common.buffers.SequenceReplayBuffer`.
        :param state: RSSM state before the first row, or ``None`` (``is_first`` is 1 at ``t = 0``
            anyway, so it only matters for windows that continue an earlier one).
        :param embed_out: if given, receives the encoder's embedding ``(B, T, E)`` under ``"embed"``
            (still attached), so a model sharing the encoder (CRSPP) needs no second encoder pass,
            and the converted reconstruction targets under ``"images"`` ``(B*T, C, H, W)`` and
            ``"vectors"`` ``(B, T, V)`` where the model has them (the auxiliary preference decoder's
            targets).
        :return: ``(loss, post, metrics)``: scalar loss with gradients; posterior states
            ``(B, T, ...)`` (still attached: detach them for behaviour learning); float metrics.
        """
        p = self.preset
        obs = self.preprocess(samples.obs)
        device = samples.action.device
        encoder = self.encoder if self._compiled is None else self._compiled["encoder"]
        decode_images = self.decoder.decode_images if self._compiled is None else self._compiled["decoder"]
        # bf16 autocast covers the conv stacks only; their outputs return to float32 at once.
        with autocast(device, self.conv_dtype):
            embed, images, vectors = encoder(obs, return_inputs=True)
        embed = embed.float()
        if embed_out is not None:
            embed_out["embed"] = embed
            for key, value in (("images", images), ("vectors", vectors)):
                if value is not None:
                    embed_out[key] = value
        post, prior = self.rssm.observe(
            embed, samples.action, samples.is_first, state, compiled=self._compiled is not None
        )
        feat = self.rssm.get_feat(post)  # (B, T, F)
        loss, terms = reconstruction_loss(
            decode_images,
            self.decoder.decode_vectors,
            *every_kth_step(feat, images, vectors, p.decoder_stride),
            p,
            self.conv_dtype,
        )
        reward_loss = -self.reward_dist(feat).log_prob(samples.reward).mean()
        cont_loss = F.binary_cross_entropy_with_logits(self.cont_logits(feat), samples.cont.to(feat.dtype))
        kl, kl_terms = self.rssm.kl_loss(post, prior)
        loss = loss + p.reward_loss_scale * reward_loss + p.cont_loss_scale * cont_loss + kl
        terms.update(reward_loss=reward_loss, cont_loss=cont_loss)
        terms.update(kl_dyn=kl_terms["dyn"], kl_rep=kl_terms["rep"], kl=kl_terms["kl"])
        with torch.no_grad():
            terms["post_entropy"] = self.rssm.entropy(post).mean()
            terms["prior_entropy"] = self.rssm.entropy(prior).mean()
        terms["loss"] = loss
        metrics = tensors_to_floats({f"world_model/{k}": v for k, v in terms.items()})
        return loss, post, metrics


def every_kth_step(
    feat: torch.Tensor, images: torch.Tensor | None, vectors: torch.Tensor | None, stride: int
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """Steps ``0, k, 2k, ...`` of each sequence of the features ``(B, T, F)``, the image targets
    ``(B*T, C, H, W)`` (rows in ``(B, T)`` order) and the vector targets ``(B, T, V)``."""
    if stride == 1:
        return feat, images, vectors
    batch, steps = feat.shape[:2]
    if images is not None:
        images = images.unflatten(0, (batch, steps))[:, ::stride].flatten(0, 1)
    if vectors is not None:
        vectors = vectors[:, ::stride]
    return feat[:, ::stride], images, vectors


def reconstruction_loss(
    decode_images: Any,
    decode_vectors: Any,
    feat: torch.Tensor,
    images: torch.Tensor | None,
    vectors: torch.Tensor | None,
    preset: Preset,
    conv_dtype: torch.dtype | None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Eq. 4's reconstruction terms of features ``feat`` ``(B, T, F)``, weighted by the preset's
    scales: image MSE summed over channels and pixels and averaged over the ``B*T`` images, in
    ``[0, 1]`` pixel units as the authors' loss (the decoder predicts ``[-1, 1]`` images, whose
    squared error is 4x that), and vector symlog MSE summed over dims.

    The world model's loss and the auxiliary preference decoder's share it, so both are in the
    same units.

    :param decode_images: features ``(N, F)`` to images ``(N, C, H, W)`` (a decoder's method).
    :param decode_vectors: features ``(B, T, F)`` to symlog vectors ``(B, T, V)``.
    :param images: converted image targets ``(B*T, C, H, W)``, or ``None``.
    :param vectors: raw vector targets ``(B, T, V)``, or ``None``.
    :param conv_dtype: the conv stacks' autocast dtype (``None``: float32).
    :return: ``(loss, terms)``: the weighted sum and the unweighted ``image_loss`` /
        ``vector_loss`` where present.
    """
    terms: dict[str, torch.Tensor] = {}
    loss = feat.new_zeros(())
    if images is not None:
        with autocast(feat.device, conv_dtype):
            pred = decode_images(feat.reshape(-1, feat.shape[-1]))
        assert pred is not None
        image_loss = F.mse_loss(pred.float(), images, reduction="sum") * (0.25 / images.shape[0])
        terms["image_loss"] = image_loss
        loss = loss + preset.image_loss_scale * image_loss
    if vectors is not None:
        pred_vec = decode_vectors(feat)
        assert pred_vec is not None
        vector_loss = (pred_vec - symlog(vectors)).square().sum(-1).mean()
        terms["vector_loss"] = vector_loss
        loss = loss + preset.vector_loss_scale * vector_loss
    return loss, terms


def tensors_to_floats(values: Mapping[str, Any]) -> dict[str, float]:
    """Convert scalar tensors (and numbers) to floats with a single device-to-host copy.

    :param values: ``{name: 0-d tensor or number}``.
    :return: ``{name: float}``.
    """
    keys = list(values)
    tensors = [k for k in keys if isinstance(values[k], torch.Tensor)]
    out = {k: float(values[k]) for k in keys if not isinstance(values[k], torch.Tensor)}
    if tensors:
        stacked = torch.stack([values[k].detach().reshape(()).to(torch.float32) for k in tensors])
        out.update(zip(tensors, stacked.cpu().tolist()))
    return {k: out[k] for k in keys}
