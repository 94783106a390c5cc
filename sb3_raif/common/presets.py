"""Size presets and constants of the R-AIF agent (section 3 and appendix A-E of the paper).

A :class:`Preset` holds every network size and every constant of the world model (eq. 3-4), the
behaviour learning (eq. 6-10), the information-gain ensemble (eq. 12-13) and the optimisers. The
named presets follow the reference configuration of the paper's authors (``configs.yaml`` of
NACLab/robust-active-inference, "(ref)" below); DreamerV3's defaults fill the constants the ref
does not change.

============  =====  ========  =====  ========  ===========  =====  ======  ==
preset        deter  stoch     cnn    mlp       heads / IG   actor  B x T   H
============  =====  ========  =====  ========  ===========  =====  ======  ==
debug         32     4 x 4     4      1 x 16    1 x 16       1x16   4 x 8   3
tiny          128    32 x 32   16     2 x 64    2 x 32       3x256  16x64   8
small         256    32 x 32   32     3 x 196   3 x 196      4x256  12x32   6
medium        512    36 x 36   40     4 x 256   3 x 256      4x512  6 x 20  4
large         1024   48 x 48   48     3 x 512   3 x 512      4x768  16x64   15
============  =====  ========  =====  ========  ===========  =====  ======  ==

``tiny`` (mountain car) and ``medium`` (Meta-World, robosuite) are the ref's ``tiny`` and ``medium``
blocks; ``debug`` is for unit tests only; ``small`` sits between tiny and medium (its cnn/mlp/head
widths are the ref's ``small`` block, its deter is halved so it stays below medium); ``large`` is
our own choice, bigger than medium in every size (the ref's ``large`` block has deter 2048 and
64 x 32 latents), with DreamerV3's default batch 16 x 64 and horizon 15. The ``rssm_units``
(hidden width of the RSSM's input/output layers) follow the ref, which sets them equal to the head
units through its ``.*\\.units`` override.

Use :func:`get_preset` to fetch a preset with overrides, e.g.
``get_preset("tiny", imagination_horizon=15)``.
"""

from __future__ import annotations

import dataclasses
import numbers
from dataclasses import dataclass, field
from typing import Any

__all__ = ["PRESETS", "PRESET_GROUPS", "Preset", "get_preset", "preset_fields_by_group"]


@dataclass(frozen=True)
class Preset:
    """All sizes and constants of the R-AIF agent, in the groups of :data:`PRESET_GROUPS`. Every
    field can be overridden (``RAIF(..., preset_kwargs=dict(deter=256))``, :func:`get_preset`).

    Sizes:

    :param deter: GRU (deterministic) state size D of the RSSM.
    :param stoch: number S of categorical latent variables.
    :param classes: number C of classes of each categorical.
    :param rssm_units: hidden width of the RSSM's input (``img_in``) and output (``img_out``,
        ``obs_out``) layers.
    :param rssm_initial: ``"learned"`` (DreamerV3: ``deter = tanh(w)`` with a learned ``w``,
        ``stoch`` = mode of its prior) or ``"zeros"``.
    :param cnn_depth: channels of the first conv stage (doubling every stage).
    :param cnn_min_res: spatial size at which the conv encoder stops halving (4 in DreamerV3).
    :param mlp_layers: hidden layers of the vector encoder and decoder.
    :param mlp_units: width of the vector encoder and decoder.
    :param head_layers: hidden layers of the reward, continue and critic heads.
    :param head_units: width of the reward, continue and critic heads.
    :param actor_layers: hidden layers of the actor.
    :param actor_units: width of the actor.
    :param norm_eps: LayerNorm epsilon (1e-3 as DreamerV3).

    Batch and imagination:

    :param batch_size: B sequences per update.
    :param sequence_length: T rows per sequence.
    :param imagination_horizon: H imagined steps from every posterior state.

    World model (eq. 3-4):

    :param unimix: uniform mix of the latent categoricals (1 %).
    :param free_bits: KL free bits (1.0), applied to dyn and rep separately.
    :param kl_dyn: scale of ``KL(sg(post) || prior)`` (0.5).
    :param kl_rep: scale of ``KL(post || sg(prior))`` (0.1).
    :param image_loss_scale: scale of the image MSE, summed over pixels in ``[0, 1]`` units (the
        authors' targets; the decoder works in ``[-1, 1]``, whose squared error is 4x as large and
        is divided by 4). ``4.0`` gives the squared error in ``[-1, 1]`` units.
    :param vector_loss_scale: scale of the symlog MSE of vector observations.
    :param decoder_stride: the world model's decoder reconstructs every k-th step of each replayed
        sequence (1, every step, as the paper's eq. 4 and the authors' code). Larger values are a
        speed option that changes what is learnt: the image decoder is the largest conv stack of
        the update (docs/speed.md has its cost and its effect on learning).
    :param reward_loss_scale: scale of the reward two-hot NLL.
    :param cont_loss_scale: scale of the continue BCE.
    :param reward_bins: two-hot bins of the reward head and the critic (255).
    :param bins_low: lowest bin, symlog space (-20).
    :param bins_high: highest bin, symlog space (20).
    :param action_clip: actions fed to the RSSM are scaled by ``sg(clip / max(clip, |a|))``
        (DreamerV3; 0 disables).

    Behaviour and the expected free energy G (eq. 6-10):

    :param gamma: discount, ``1 - 1 / 333`` (SB3's name; ``RAIF(gamma=...)`` sets it).
    :param gae_lambda: lambda of the lambda-return (0.95; SB3's name; ``RAIF(gae_lambda=...)``).
    :param g_reward: scale of ``r_hat`` in ``G`` (1.0).
    :param g_similarity: scale of ``cos(s, sg(s_hat))`` in ``G`` (1.0).
    :param g_info_gain: scale of ``-IG`` in ``G`` (1.0).
    :param actor_dist: ``"tanh_normal"`` (default: the paper's "tanh-normalized" Gaussian sample,
        a tanh-squashed normal) or ``"normal"`` (the authors' code and DreamerV3:
        ``Normal(tanh(mean), std)``, samples clipped where they meet the env); ``docs/raif.md``
        has the measurements behind the default.
    :param actor_min_std: lower std bound of the actor (0.1).
    :param actor_max_std: upper std bound of the actor (1.0).
    :param actor_entropy: eta, weight of the policy entropy ``H[pi]`` (3e-4).
    :param state_entropy: zeta, weight of the world-model entropy ``H[p(s_t+1 | s_t, a_t)]`` (3e-4).
    :param state_entropy_weighted: multiply eq. 10's world-model entropy term by the imagination
        weights (the discounted continue products) as the advantage and the policy entropy are
        (``True``, the earlier default here), or subtract it unweighted after the weighting (the
        authors' code, the default).
    :param actor_refresh: weight of the actor-refresh term (0.5).
    :param critic_loss: the critic's output and loss: ``"twohot"`` (default: the authors' code and
        DreamerV3, a two-hot distribution over ``reward_bins`` symlog bins, scored by its negative
        log-likelihood) or ``"mse"`` (the paper's eq. 9 as written: one value, scored by squared
        error); both regularised towards the slow critic. ``docs/raif.md`` has why the default
        is the authors' and what the paper's form measured.
    :param critic_ema: mix of the slow critic EMA per update (0.02).
    :param critic_slow_reg: weight of the critic's regulariser towards the slow critic (1.0).
    :param return_decay: decay of the PEMA return normaliser (0.99).
    :param return_low: lower percentile of PEMA, as a fraction (0.05).
    :param return_high: upper percentile of PEMA, as a fraction (0.95).

    Information gain (eq. 12-13):

    :param ig_layers: hidden layers of each information-gain ensemble member (appendix D).
    :param ig_units: width of each information-gain ensemble member.
    :param ig_members: number N of ensemble members (4).
    :param ig_min_std: lower bound of the members' learned sigma (0.1); ``ig_min_std = ig_max_std =
        1`` is the authors' fixed sigma, which makes eq. 13's second entropy term a constant.
    :param ig_max_std: upper bound of the members' learned sigma (1.0).
    :param ig_debias: subtract the IG estimate's expected value when all members agree (about
        -0.18 nats for N = 4; a constant, no gradient change); ``False`` is eq. 13 literally.
    :param ig_mean_act: activation of the members' predicted mean: ``"tanh"`` (the authors' code,
        whose normal heads squash the mean into ``(-1, 1)``, the range of a one-hot target) or
        ``"identity"`` (a linear mean, the earlier default here).
    :param ig_transition: which imagined transition eq. 13 scores at step ``tau = 1 .. H`` of
        ``G``: ``"leaving"`` (the authors' code: the transition out of ``s_tau``, from
        ``(s_tau, a_tau)``, with ``a_H`` drawn from the actor at the last imagined state) or
        ``"entering"`` (the transition into ``s_tau``, from ``(s_{tau-1}, a_{tau-1})``, this
        earlier default here).
    :param ig_scale: factor of eq. 13's IG before it enters ``G``; ``None`` (default) is the authors'
        ``1 / sqrt(stoch)`` (their runs' tuning, not in the paper), see :attr:`info_gain_scale`.

    Preference model, CRSPP (eq. 5):

    :param contrast_scale: weight of the CRSPP contrastive term (1.0).
    :param crspp_kl_average: how eq. 5's masked KL is averaged: ``"batch"`` (over all ``B x T``
        steps, as eq. 5 and the authors' code) or ``"positive"`` (over the ``rho > 0`` steps only).
    :param crspp_target: the world-model state eq. 5's cosine compares with: ``"sample"`` (the
        paper's ``s_t ~ sg(q_theta(s_t | o_t))``, the default), ``"expected"`` (the cosine's exact
        expectation over that sample, computed from the posterior's probabilities: the same
        objective without the noise of one draw, which at small budgets, with a near-uniform
        posterior, is most of the target) or ``"mode"`` (the posterior's most likely classes: not
        eq. 5's expectation, but the state the goal images decode); docs/pictures.md.
    :param crspp_initial: where CRSPP's filtering starts and resets: ``"world_model"`` (the
        authors' code, where both models are one module: the world model's initial state, learned
        with ``rssm_initial="learned"``) or ``"own"`` (an initial state of CRSPP's own, this
        earlier default here).

    Optimisers (Adam; the world model's learning rate is ``RAIF(learning_rate=...)``, 1e-4):

    :param model_eps: Adam epsilon of the world model and CRSPP (1e-8).
    :param model_clip: their gradient-norm clip (1000).
    :param actor_lr: actor learning rate (3e-5).
    :param actor_eps: actor Adam epsilon (1e-5).
    :param actor_clip: actor gradient-norm clip (100).
    :param critic_lr: critic learning rate (3e-5).
    :param critic_eps: critic Adam epsilon (1e-5).
    :param critic_clip: critic gradient-norm clip (100).
    :param ig_lr: IG ensemble learning rate (1e-4).
    :param ig_eps: IG ensemble Adam epsilon (1e-5).
    :param ig_clip: IG ensemble gradient-norm clip (100).
    """

    # sizes
    deter: int
    stoch: int
    classes: int
    rssm_units: int
    cnn_depth: int
    mlp_layers: int
    mlp_units: int
    head_layers: int
    head_units: int
    actor_layers: int
    actor_units: int
    ig_layers: int
    ig_units: int
    batch_size: int
    sequence_length: int
    imagination_horizon: int
    ig_members: int = 4
    ig_min_std: float = 0.1
    ig_max_std: float = 1.0
    ig_debias: bool = True
    ig_mean_act: str = "tanh"
    ig_transition: str = "leaving"
    cnn_min_res: int = 4
    rssm_initial: str = "learned"
    norm_eps: float = 1e-3
    # world model
    unimix: float = 0.01
    free_bits: float = 1.0
    kl_dyn: float = 0.5
    kl_rep: float = 0.1
    image_loss_scale: float = 1.0
    vector_loss_scale: float = 1.0
    decoder_stride: int = 1
    reward_loss_scale: float = 1.0
    cont_loss_scale: float = 1.0
    reward_bins: int = 255
    bins_low: float = -20.0
    bins_high: float = 20.0
    action_clip: float = 1.0
    # behaviour
    actor_dist: str = "tanh_normal"
    actor_min_std: float = 0.1
    actor_max_std: float = 1.0
    actor_entropy: float = 3e-4
    state_entropy: float = 3e-4
    state_entropy_weighted: bool = False
    critic_loss: str = "twohot"
    critic_ema: float = 0.02
    critic_slow_reg: float = 1.0
    return_decay: float = 0.99
    return_low: float = 0.05
    return_high: float = 0.95
    gamma: float = 1.0 - 1.0 / 333.0
    gae_lambda: float = 0.95
    actor_refresh: float = 0.5
    contrast_scale: float = 1.0
    crspp_kl_average: str = "batch"
    crspp_target: str = "sample"
    crspp_initial: str = "world_model"
    g_reward: float = 1.0
    g_similarity: float = 1.0
    g_info_gain: float = 1.0
    ig_scale: float | None = None
    # optimisers
    model_eps: float = 1e-8
    model_clip: float = 1000.0
    actor_lr: float = 3e-5
    actor_eps: float = 1e-5
    actor_clip: float = 100.0
    critic_lr: float = 3e-5
    critic_eps: float = 1e-5
    critic_clip: float = 100.0
    ig_lr: float = 1e-4
    ig_eps: float = 1e-5
    ig_clip: float = 100.0
    name: str = field(default="custom", compare=False)

    def _check_types(self) -> None:
        """Each field of its declared type: ``deter="big"`` names the field, not ``int()``."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            declared = str(f.type)  # "int", "float", "float | None", ... (postponed annotations)
            if declared.endswith("| None"):
                if value is None:
                    continue
                declared = declared[: -len("| None")].strip()
            if declared == "bool":
                ok, kind = isinstance(value, bool), "a bool"
            elif declared == "int":
                ok, kind = isinstance(value, numbers.Integral) and not isinstance(value, bool), "an int"
            elif declared == "float":
                ok, kind = isinstance(value, numbers.Real) and not isinstance(value, bool), "a number"
            elif declared == "str":
                ok, kind = isinstance(value, str), "a string"
            else:
                continue
            if not ok:
                raise ValueError(f"Preset.{f.name} must be {kind}, got {value!r} ({type(value).__name__})")

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Unpickle, also a preset saved by an earlier version (a model saved before these fields).

        Such a model keeps what it was trained with: the tanh-squashed actor, CRSPP's KL averaged
        over the positive steps, no IG scale, the image loss in ``[-1, 1]`` units, and its
        ``discount`` / ``return_lambda`` under their current names (``gamma`` / ``gae_lambda``);
        a model saved before ``ig_transition`` existed also keeps the four choices that then moved
        to the authors' code (:data:`_BEFORE_AUTHORS_FIELDS`).
        """
        state = dict(state)
        if "actor_dist" not in state:
            state.update(_LEGACY_FIELDS)
            state["image_loss_scale"] = 4.0 * float(state.get("image_loss_scale", 1.0))
        if "ig_transition" not in state:
            state.update(_BEFORE_AUTHORS_FIELDS)
        for old, new in (("discount", "gamma"), ("return_lambda", "gae_lambda")):
            if old in state:
                state[new] = state.pop(old)
        known = {f.name for f in dataclasses.fields(self)}
        for key, value in state.items():
            if key in known:  # fields an earlier version had and this one dropped are left out
                object.__setattr__(self, key, value)
        for f in dataclasses.fields(self):
            if f.name not in state and f.default is not dataclasses.MISSING:
                object.__setattr__(self, f.name, f.default)

    def __post_init__(self) -> None:
        self._check_types()
        positive = (
            "deter", "stoch", "classes", "rssm_units", "cnn_depth", "cnn_min_res", "mlp_units",
            "head_units", "actor_units", "ig_units", "ig_members", "batch_size", "sequence_length",
            "imagination_horizon", "reward_bins", "decoder_stride",
        )  # fmt: skip
        for key in positive:
            if int(getattr(self, key)) < 1:
                raise ValueError(f"Preset.{key} must be >= 1, got {getattr(self, key)}")
        for key in ("mlp_layers", "head_layers", "actor_layers", "ig_layers"):
            if int(getattr(self, key)) < 0:
                raise ValueError(f"Preset.{key} must be >= 0, got {getattr(self, key)}")
        if self.rssm_initial not in ("learned", "zeros"):
            raise ValueError(f"Preset.rssm_initial must be 'learned' or 'zeros', got {self.rssm_initial!r}")
        choices = {
            "actor_dist": ("normal", "tanh_normal"),
            "crspp_kl_average": ("batch", "positive"),
            "crspp_target": ("sample", "expected", "mode"),
            "critic_loss": ("twohot", "mse"),
            "ig_mean_act": ("tanh", "identity"),
            "ig_transition": ("leaving", "entering"),
            "crspp_initial": ("world_model", "own"),
        }
        for key, allowed in choices.items():
            if getattr(self, key) not in allowed:
                raise ValueError(f"Preset.{key} must be one of {allowed}, got {getattr(self, key)!r}")
        if self.ig_scale is not None and not self.ig_scale >= 0.0:
            raise ValueError(f"Preset.ig_scale must be >= 0 or None, got {self.ig_scale}")
        if not 0.0 < self.ig_min_std <= self.ig_max_std:
            raise ValueError(f"need 0 < ig_min_std <= ig_max_std, got {self.ig_min_std}, {self.ig_max_std}")
        if not 0.0 < self.actor_min_std <= self.actor_max_std:
            raise ValueError(
                f"need 0 < actor_min_std <= actor_max_std, got {self.actor_min_std}, {self.actor_max_std}"
            )
        if not 0.0 <= self.unimix < 1.0:
            raise ValueError(f"Preset.unimix must be in [0, 1), got {self.unimix}")
        if not 0.0 < self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError(
                f"need 0 < gamma <= 1 and 0 <= gae_lambda <= 1, got {self.gamma}, {self.gae_lambda}"
            )

    @property
    def info_gain_scale(self) -> float:
        """The factor of IG in ``G``: ``ig_scale``, or ``1 / sqrt(stoch)`` when it is ``None``."""
        return 1.0 / self.stoch**0.5 if self.ig_scale is None else float(self.ig_scale)

    @property
    def stoch_size(self) -> int:
        """Flattened size ``stoch * classes`` of the one-hot latent."""
        return self.stoch * self.classes

    @property
    def feat_size(self) -> int:
        """Size of the model feature ``concat(deter, flat stoch)``."""
        return self.deter + self.stoch * self.classes

    def group(self, name: str) -> dict[str, Any]:
        """The values of one of :data:`PRESET_GROUPS` (``"world_model"``, ``"behaviour"``, ...)."""
        if name not in PRESET_GROUPS:
            raise ValueError(f"Unknown preset group {name!r}; groups: {', '.join(PRESET_GROUPS)}")
        return {key: getattr(self, key) for key in PRESET_GROUPS[name]}

    def replace(self, **overrides: Any) -> Preset:
        """Copy with some fields changed (see :func:`get_preset` for the checks)."""
        return get_preset(self, **overrides)


#: The preset's fields by what they set, in the order of the update (``docs/raif.md`` has the table):
#: network sizes; batch and imagination; the world model (eq. 3-4); the behaviour (eq. 6-10); the
#: information-gain ensemble (eq. 12-13); the preference model CRSPP (eq. 5); the optimisers.
PRESET_GROUPS: dict[str, tuple[str, ...]] = {
    "sizes": (
        "deter", "stoch", "classes", "rssm_units", "rssm_initial", "cnn_depth", "cnn_min_res",
        "mlp_layers", "mlp_units", "head_layers", "head_units", "actor_layers", "actor_units", "norm_eps",
    ),
    "batch": ("batch_size", "sequence_length", "imagination_horizon"),
    "world_model": (
        "unimix", "free_bits", "kl_dyn", "kl_rep", "image_loss_scale", "vector_loss_scale",
        "decoder_stride", "reward_loss_scale", "cont_loss_scale", "reward_bins", "bins_low", "bins_high",
        "action_clip",
    ),
    "behaviour": (
        "gamma", "gae_lambda", "g_reward", "g_similarity", "g_info_gain", "actor_dist", "actor_min_std",
        "actor_max_std", "actor_entropy", "state_entropy", "state_entropy_weighted", "actor_refresh",
        "critic_loss", "critic_ema", "critic_slow_reg", "return_decay", "return_low", "return_high",
    ),
    "information_gain": (
        "ig_layers", "ig_units", "ig_members", "ig_min_std", "ig_max_std", "ig_debias", "ig_mean_act",
        "ig_transition", "ig_scale",
    ),
    "preference": ("contrast_scale", "crspp_kl_average", "crspp_target", "crspp_initial"),
    "optimisers": (
        "model_eps", "model_clip", "actor_lr", "actor_eps", "actor_clip", "critic_lr", "critic_eps",
        "critic_clip", "ig_lr", "ig_eps", "ig_clip",
    ),
}  # fmt: skip


def preset_fields_by_group() -> str:
    """The preset's fields as ``group: field, field; group: ...`` (for error messages)."""
    return "; ".join(f"{group}: {', '.join(names)}" for group, names in PRESET_GROUPS.items())


#: What a preset pickled before ``actor_dist`` existed was trained with (see ``Preset.__setstate__``).
_LEGACY_FIELDS: dict[str, Any] = {
    "actor_dist": "tanh_normal",
    "crspp_kl_average": "positive",
    "ig_scale": 1.0,
}

#: What a preset pickled before ``ig_transition`` existed was trained with: the four choices that
#: then moved to the authors' code (docs/raif.md, "Differences from the paper and the authors' code").
_BEFORE_AUTHORS_FIELDS: dict[str, Any] = {
    "ig_mean_act": "identity",
    "ig_transition": "entering",
    "state_entropy_weighted": True,
    "crspp_initial": "own",
}


PRESETS: dict[str, Preset] = {
    "debug": Preset(
        name="debug",
        deter=32, stoch=4, classes=4, rssm_units=16, cnn_depth=4, mlp_layers=1, mlp_units=16,
        head_layers=1, head_units=16, actor_layers=1, actor_units=16, ig_layers=1, ig_units=16,
        batch_size=4, sequence_length=8, imagination_horizon=3,
    ),
    "tiny": Preset(
        name="tiny",
        deter=128, stoch=32, classes=32, rssm_units=32, cnn_depth=16, mlp_layers=2, mlp_units=64,
        head_layers=2, head_units=32, actor_layers=3, actor_units=256, ig_layers=2, ig_units=32,
        batch_size=16, sequence_length=64, imagination_horizon=8,
    ),
    "small": Preset(
        name="small",
        deter=256, stoch=32, classes=32, rssm_units=196, cnn_depth=32, mlp_layers=3, mlp_units=196,
        head_layers=3, head_units=196, actor_layers=4, actor_units=256, ig_layers=3, ig_units=196,
        batch_size=12, sequence_length=32, imagination_horizon=6,
    ),
    "medium": Preset(
        name="medium",
        deter=512, stoch=36, classes=36, rssm_units=256, cnn_depth=40, mlp_layers=4, mlp_units=256,
        head_layers=3, head_units=256, actor_layers=4, actor_units=512, ig_layers=3, ig_units=256,
        batch_size=6, sequence_length=20, imagination_horizon=4,
    ),
    "large": Preset(
        name="large",
        deter=1024, stoch=48, classes=48, rssm_units=512, cnn_depth=48, mlp_layers=3, mlp_units=512,
        head_layers=3, head_units=512, actor_layers=4, actor_units=768, ig_layers=3, ig_units=512,
        batch_size=16, sequence_length=64, imagination_horizon=15,
    ),
}  # fmt: skip


def get_preset(name_or_preset: str | Preset, **overrides: Any) -> Preset:
    """Fetch a named preset (or take a :class:`Preset`) and override some of its fields.

    :param name_or_preset: one of :data:`PRESETS` (``debug``, ``tiny``, ``small``, ``medium``,
        ``large``) or a :class:`Preset` instance.
    :param overrides: field values to replace, e.g. ``deter=256``.
    :return: a new frozen :class:`Preset` (the named presets are never modified).
    :raises ValueError: for an unknown preset name or field name, or an invalid value.
    """
    if isinstance(name_or_preset, Preset):
        base = name_or_preset
    elif isinstance(name_or_preset, str):
        if name_or_preset not in PRESETS:
            raise ValueError(f"Unknown preset {name_or_preset!r}; valid presets: {', '.join(PRESETS)}")
        base = PRESETS[name_or_preset]
    else:
        raise TypeError(f"Expected a preset name or a Preset, got {type(name_or_preset).__name__}")
    if not overrides:
        return base
    valid = [f.name for f in dataclasses.fields(Preset)]
    unknown = sorted(set(overrides) - set(valid))
    if unknown:
        raise ValueError(
            f"Unknown preset field(s) {unknown}; the fields by group: {preset_fields_by_group()}"
        )
    return dataclasses.replace(base, **overrides)
