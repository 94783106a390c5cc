"""Probability distributions used by the R-AIF world model and actor.

Everything here follows DreamerV3 (Hafner et al., 2023), on which R-AIF's world model (eq. 3-4 of
the paper) and behaviour learning (eq. 6-10) are built:

* :func:`symlog` / :func:`symexp`: the squashing used for vector inputs, rewards and values.
* two-hot encoding over bins in symlog space (:func:`twohot_encode`, :class:`TwoHotDist`): the
  reward head and the critic.
* :class:`OneHotDist`: the discrete latent (``stoch`` categoricals of ``classes`` each) with 1 %
  uniform mixing and straight-through gradients, and :func:`kl_categorical` for KL balancing.
* the continuous actor ``pi(a|s)``: :class:`BoundedTanhNormal`, the paper's tanh-squashed
  Gaussian with the std bounded to ``[min_std, max_std]`` (the default), and :class:`BoundedNormal`,
  the authors' code's and DreamerV3's ``Normal(tanh(mean), std)`` with the same std bound (an
  option).

All functions are batched over arbitrary leading dimensions.
"""

from __future__ import annotations

import math
from typing import TypeVar

import torch
import torch.nn.functional as F

__all__ = [
    "BoundedNormal",
    "BoundedTanhNormal",
    "OneHotDist",
    "SquaredErrorDist",
    "TwoHotDist",
    "kl_categorical",
    "make_bins",
    "symexp",
    "symlog",
    "twohot_decode",
    "twohot_encode",
    "unimix_probs",
]


# ----------------------------------------------------------------------------------------------
# symlog / symexp
# ----------------------------------------------------------------------------------------------
def symlog(x: torch.Tensor) -> torch.Tensor:
    """Symmetric log squashing ``sign(x) * ln(1 + |x|)`` (DreamerV3, eq. 1 of that paper).

    :param x: any tensor.
    :return: tensor of the same shape.
    """
    return torch.sign(x) * torch.log1p(torch.abs(x))


def symexp(x: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`symlog`: ``sign(x) * (exp(|x|) - 1)``.

    :param x: any tensor.
    :return: tensor of the same shape.
    """
    return torch.sign(x) * torch.expm1(torch.abs(x))


# ----------------------------------------------------------------------------------------------
# two-hot over symlog bins
# ----------------------------------------------------------------------------------------------
def make_bins(
    num_bins: int = 255,
    low: float = -20.0,
    high: float = 20.0,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Bin centres uniformly spaced in symlog space (DreamerV3 reward head and critic).

    :param num_bins: number of bins K (255 in DreamerV3 and the paper).
    :param low: lowest bin, in symlog space.
    :param high: highest bin, in symlog space.
    :param device: torch device.
    :param dtype: floating dtype.
    :return: ``(K,)`` increasing tensor.
    """
    if num_bins < 2:
        raise ValueError(f"num_bins must be >= 2, got {num_bins}")
    if not high > low:
        raise ValueError(f"need high > low, got low={low}, high={high}")
    # Built in float64 from exact fractions i / (K - 1) so that a symmetric range has an exact 0
    # bin (float32 ``linspace`` puts it at ~7e-8), then cast.
    frac = torch.arange(num_bins, dtype=torch.float64) / (num_bins - 1)
    return (low + (high - low) * frac).to(device=device, dtype=dtype)


def twohot_encode(y: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """Two-hot target of ``symlog(y)`` over ``bins`` (DreamerV3).

    The weight is split between the two neighbouring bins so that the weighted bin average equals
    ``symlog(y)`` exactly; values outside ``[bins[0], bins[-1]]`` put all weight on the edge bin.

    :param y: ``(...)`` raw (not symlog'd) targets, e.g. rewards or lambda-returns.
    :param bins: ``(K,)`` increasing bin centres in symlog space (see :func:`make_bins`).
    :return: ``(..., K)`` weights summing to 1 over the last dimension.
    """
    num_bins = bins.shape[-1]
    x = symlog(y).to(bins.dtype).clamp(bins[0], bins[-1])
    # Index of the bin at or below x, kept in [0, K-2] so that ``below + 1`` is always valid.
    below = (torch.searchsorted(bins, x.contiguous(), right=True) - 1).clamp(0, num_bins - 2)
    above = below + 1
    lo_val, hi_val = bins[below], bins[above]
    w_above = ((x - lo_val) / (hi_val - lo_val)).clamp(0.0, 1.0)
    w_below = 1.0 - w_above
    return F.one_hot(below, num_bins).to(bins.dtype) * w_below.unsqueeze(-1) + F.one_hot(above, num_bins).to(
        bins.dtype
    ) * w_above.unsqueeze(-1)


def twohot_decode(probs: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
    """Expected value ``symexp(sum_k probs_k * bins_k)`` (DreamerV3's two-hot mean).

    :param probs: ``(..., K)`` weights over the bins (e.g. a softmax or a two-hot target).
    :param bins: ``(K,)`` bin centres in symlog space.
    :return: ``(...)`` values in the raw (symexp'd) space.
    """
    return symexp((probs * bins).sum(-1))


class TwoHotDist:
    """Categorical over symlog bins read as a real-valued prediction (reward head, critic).

    :param logits: ``(..., K)`` unnormalised log-probabilities.
    :param bins: ``(K,)`` bin centres in symlog space (see :func:`make_bins`).
    """

    def __init__(self, logits: torch.Tensor, bins: torch.Tensor) -> None:
        if logits.shape[-1] != bins.shape[-1]:
            raise ValueError(f"logits have {logits.shape[-1]} bins, bins tensor has {bins.shape[-1]}")
        self.logits = logits
        self.bins = bins.to(device=logits.device, dtype=logits.dtype)

    @property
    def probs(self) -> torch.Tensor:
        """``(..., K)`` softmax of the logits."""
        return torch.softmax(self.logits, dim=-1)

    def mean(self) -> torch.Tensor:
        """Prediction ``symexp(sum_k softmax_k * bins_k)``, as in DreamerV3 (shape ``(...)``)."""
        return twohot_decode(self.probs, self.bins)

    def mode(self) -> torch.Tensor:
        """Same as :meth:`mean` (DreamerV3 uses the mean as the point prediction)."""
        return self.mean()

    def log_prob(self, y: torch.Tensor) -> torch.Tensor:
        """Two-hot log-likelihood ``sum_k twohot(symlog y)_k * log_softmax(logits)_k``.

        :param y: ``(...)`` raw targets; callers apply stop-gradient to targets themselves.
        :return: ``(...)`` log-likelihoods (negate for the loss).
        """
        target = twohot_encode(y, self.bins)
        return (target * torch.log_softmax(self.logits, dim=-1)).sum(-1)


class SquaredErrorDist:
    """A real-valued prediction scored by squared error (the paper's value loss, eq. 9).

    ``log_prob(y) = -(y - value)^2 / 2``: a unit-variance Gaussian's log-density up to its
    constant, so ``-log_prob`` is the squared error and the critic's loss keeps one form for both
    heads. Its ``mean`` and ``mode`` are the value itself.

    :param value: ``(...)`` predictions in raw (not symlog) units.
    """

    def __init__(self, value: torch.Tensor) -> None:
        self.value = value

    def mean(self) -> torch.Tensor:
        """The prediction, shape ``(...)``."""
        return self.value

    def mode(self) -> torch.Tensor:
        """Same as :meth:`mean`."""
        return self.value

    def log_prob(self, y: torch.Tensor) -> torch.Tensor:
        """``-(y - value)^2 / 2``; callers apply stop-gradient to targets themselves."""
        return -0.5 * (y - self.value).square()


# ----------------------------------------------------------------------------------------------
# straight-through one-hot categorical with unimix (discrete latent of the RSSM)
# ----------------------------------------------------------------------------------------------
def unimix_probs(logits: torch.Tensor, unimix: float = 0.01) -> torch.Tensor:
    """``(1 - unimix) * softmax(logits) + unimix / classes`` over the last dimension.

    The uniform floor (DreamerV3, "1% unimix") keeps every class probability at least
    ``unimix / classes`` so that KL terms and log-probabilities stay finite.

    :param logits: ``(..., classes)`` logits.
    :param unimix: uniform mixing weight in ``[0, 1)``.
    :return: ``(..., classes)`` probabilities.
    """
    if not 0.0 <= unimix < 1.0:
        raise ValueError(f"unimix must be in [0, 1), got {unimix}")
    probs = torch.softmax(logits, dim=-1)
    if unimix > 0.0:
        # in place on the product (mul's backward does not need its output): one pass less
        probs = probs.mul(1.0 - unimix).add_(unimix / logits.shape[-1])
    return probs


class _StraightThrough(torch.autograd.Function):
    """``onehot`` in the forward pass, the gradient of ``probs`` in the backward pass.

    The value and gradient of ``onehot + probs - sg(probs)`` (Bengio et al. 2013) without its two
    full-size elementwise passes (the RSSM samples ``(N, stoch, classes)`` latents at every step).
    """

    @staticmethod
    def forward(ctx, onehot: torch.Tensor, probs: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        return onehot.view_as(onehot)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[None, torch.Tensor]:  # type: ignore[override]
        return None, grad


def straight_through(onehot: torch.Tensor, probs: torch.Tensor) -> torch.Tensor:
    """``onehot`` carrying the gradient of ``probs`` (plain ``onehot`` when no gradient is needed).

    :param onehot: ``(..., classes)`` one-hot values (no gradient).
    :param probs: ``(..., classes)`` probabilities they were drawn from.
    """
    if probs.requires_grad and torch.is_grad_enabled():
        return _StraightThrough.apply(onehot, probs)
    return onehot


def onehot_from_index(index: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """One-hot ``(..., classes)`` of ``index`` ``(...)`` in the dtype and shape of ``like``.

    A float zeros + scatter: ``F.one_hot`` builds an int64 tensor first and then needs a cast.
    """
    return torch.zeros_like(like, memory_format=torch.contiguous_format).scatter_(
        -1, index.unsqueeze(-1), 1.0
    )


class OneHotDist:
    """Factorised categorical over ``(..., stoch, classes)`` with straight-through gradients.

    This is the RSSM's discrete latent (DreamerV2/V3; world model eq. 3 of the paper). Samples and
    modes are one-hot in the forward pass and carry the gradient of the probabilities
    (``sample + probs - sg(probs)``, Bengio et al. 2013). Log-probabilities and entropies are
    summed over the ``stoch`` dimension, so they have the batch shape ``(...)``.

    :param logits: ``(..., stoch, classes)`` logits.
    :param unimix: uniform mixing weight (0.01 in DreamerV3 and the paper).
    """

    def __init__(self, logits: torch.Tensor, unimix: float = 0.01) -> None:
        if logits.dim() < 2:
            raise ValueError(f"logits must have shape (..., stoch, classes), got {tuple(logits.shape)}")
        self.unimix = unimix
        self.probs = unimix_probs(logits, unimix)
        self._logits: torch.Tensor | None = None

    @property
    def logits(self) -> torch.Tensor:
        """Logits of the mixed distribution, ``log(probs)`` (finite: the probabilities are floored).

        Computed on first use: sampling never needs them.
        """
        if self._logits is None:
            self._logits = torch.log(self.probs)
        return self._logits

    @property
    def classes(self) -> int:
        """Number of classes per categorical."""
        return self.probs.shape[-1]

    def _straight_through(self, onehot: torch.Tensor) -> torch.Tensor:
        return straight_through(onehot, self.probs)

    def sample(self) -> torch.Tensor:
        """One-hot sample ``(..., stoch, classes)`` with a straight-through gradient."""
        flat = self.probs.detach().reshape(-1, self.classes)
        index = torch.multinomial(flat, 1).squeeze(-1).reshape(self.probs.shape[:-1])
        return self._straight_through(onehot_from_index(index, self.probs.detach()))

    rsample = sample

    def mode(self) -> torch.Tensor:
        """One-hot argmax ``(..., stoch, classes)`` with a straight-through gradient."""
        probs = self.probs.detach()
        return self._straight_through(onehot_from_index(probs.argmax(-1), probs))

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        """Log-probability of one-hot ``value`` ``(..., stoch, classes)``, summed over ``stoch``.

        :return: ``(...)`` tensor.
        """
        return (value * self.logits).sum((-1, -2))

    def entropy(self) -> torch.Tensor:
        """Entropy of the mixed distribution, summed over ``stoch`` (shape ``(...)``)."""
        return -(self.probs * self.logits).sum((-1, -2))


def kl_categorical(p_logits: torch.Tensor, q_logits: torch.Tensor, unimix: float = 0.01) -> torch.Tensor:
    """``KL(p || q)`` between two unimix'd factorised categoricals, summed over ``stoch``.

    Used for KL balancing (DreamerV3, appendix B: dyn 0.5 with sg(posterior), rep 0.1 with sg(prior))
    and for the CRSPP KL term (eq. 5). Stop-gradients are applied by the caller, e.g.
    ``kl_categorical(post.detach(), prior)`` for the dynamics term.

    :param p_logits: ``(..., stoch, classes)`` logits of the first argument (e.g. posterior).
    :param q_logits: ``(..., stoch, classes)`` logits of the second argument (e.g. prior).
    :param unimix: uniform mixing weight applied to both.
    :return: ``(...)`` non-negative KL values.
    """
    p = unimix_probs(p_logits, unimix)
    q = unimix_probs(q_logits, unimix)
    return (p * (torch.log(p) - torch.log(q))).sum((-1, -2))


# ----------------------------------------------------------------------------------------------
# continuous actors
# ----------------------------------------------------------------------------------------------
_ATANH_LIMIT = 1.0 - 1e-6
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def _bounded_std(raw_std: torch.Tensor, min_std: float, max_std: float) -> torch.Tensor:
    """DreamerV3's bounded std ``(max - min) * sigmoid(raw + 2) + min`` (``+2`` starts it near max)."""
    if not 0.0 < min_std <= max_std:
        raise ValueError(f"need 0 < min_std <= max_std, got {min_std}, {max_std}")
    return (max_std - min_std) * torch.sigmoid(raw_std + 2.0) + min_std


_G = TypeVar("_G", bound="_BoundedGaussian")


class _BoundedGaussian:
    """A diagonal Gaussian ``N(mean, std)`` with DreamerV3's bounded std: the part both actors share.

    The last dimension is the action dimension; log-densities and entropies are summed over it.
    """

    def __init__(self, mean: torch.Tensor, raw_std: torch.Tensor, min_std: float, max_std: float) -> None:
        if mean.shape != raw_std.shape:
            raise ValueError(f"mean {tuple(mean.shape)} and raw_std {tuple(raw_std.shape)} differ")
        self.mean = mean
        self.std = _bounded_std(raw_std, min_std, max_std)

    @classmethod
    def from_output(cls: type[_G], output: torch.Tensor, min_std: float = 0.1, max_std: float = 1.0) -> _G:
        """Build from one network output ``(..., 2A)`` split into ``(mean, raw_std)`` halves.

        :param output: ``(..., 2A)`` tensor.
        :param min_std: lower std bound.
        :param max_std: upper std bound.
        """
        mean, raw_std = output.chunk(2, dim=-1)
        return cls(mean, raw_std, min_std, max_std)

    def _gaussian_log_prob(self, x: torch.Tensor) -> torch.Tensor:
        """Per-dimension log-density of ``x`` under ``N(mean, std)`` ``(..., A)``."""
        z = (x - self.mean) / self.std
        return -0.5 * z.square() - torch.log(self.std) - _LOG_SQRT_2PI

    def rsample(self) -> torch.Tensor:
        raise NotImplementedError

    def sample(self) -> torch.Tensor:
        """Action without gradient ``(..., A)``."""
        with torch.no_grad():
            return self.rsample()

    def entropy(self) -> torch.Tensor:
        """Gaussian entropy ``sum_i (0.5 * log(2 pi e) + log std_i)`` ``(...)`` (eq. 10's ``H[pi]``)."""
        return (0.5 + _LOG_SQRT_2PI + torch.log(self.std)).sum(-1)


class BoundedNormal(_BoundedGaussian):
    """``Normal(tanh(mean), std)``, std in ``[min_std, max_std]``: the actor of the authors' code.

    ``preset.actor_dist="normal"``; the default is :class:`BoundedTanhNormal`, as the paper's text.

    The authors' code (and DreamerV3) squash only the *mean* into the action bounds; samples are
    plain Gaussian, may leave ``[-1, 1]`` and are clipped where they meet the env (the world model's
    RSSM scales its action input by ``sg(1 / max(1, |a|))``). The log-density of an action on a
    bound is therefore an ordinary Gaussian value: expert actions at ``+-1`` in the actor-refresh
    term (eq. 10) get gradients of the same size as interior actions at the same distance from
    the mean (a tanh-squashed normal scores them through ``atanh(1 - 1e-6)``). The entropy is the
    Gaussian's, exact. The last dimension is the action dimension; log-probabilities and
    entropies are summed over it.

    :param mean: ``(..., A)`` unbounded network output; the mean is ``tanh(mean)``.
    :param raw_std: ``(..., A)`` unbounded network output mapped to the std.
    :param min_std: lower std bound (0.1).
    :param max_std: upper std bound (1.0).
    """

    def __init__(
        self, mean: torch.Tensor, raw_std: torch.Tensor, min_std: float = 0.1, max_std: float = 1.0
    ) -> None:
        super().__init__(torch.tanh(mean), raw_std, min_std, max_std)

    def rsample(self) -> torch.Tensor:
        """Reparameterised action ``tanh(mean) + std * eps`` ``(..., A)`` (not clipped)."""
        return self.mean + self.std * torch.randn_like(self.mean)

    def sample_and_log_prob(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised action and its log-density ``((..., A), (...))``."""
        noise = torch.randn_like(self.mean)
        action = self.mean + self.std * noise
        log_prob = (-0.5 * noise.square() - torch.log(self.std) - _LOG_SQRT_2PI).sum(-1)
        return action, log_prob

    def log_prob(self, action: torch.Tensor) -> torch.Tensor:
        """Gaussian log-density of ``action`` ``(..., A)``, summed over A (finite everywhere)."""
        return self._gaussian_log_prob(action).sum(-1)

    def mode(self) -> torch.Tensor:
        """Deterministic action ``tanh(mean)`` ``(..., A)``."""
        return self.mean


def _log_one_minus_tanh_sq(u: torch.Tensor) -> torch.Tensor:
    """``log(1 - tanh(u)^2)`` computed stably as ``2 * (log 2 - u - softplus(-2u))``."""
    return 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))


class BoundedTanhNormal(_BoundedGaussian):
    """Tanh-squashed diagonal Gaussian with a bounded std (``preset.actor_dist="tanh_normal"``, default).

    The paper's text describes the action as "tanh-normalized sampled from the Gaussian": this
    class, the default. The authors' code uses :class:`BoundedNormal` instead
    (``actor_dist="normal"``). Samples here always lie inside the bounds, but actions on a bound
    are scored through ``atanh(1 - 1e-6)`` (in the actor refresh, eq. 10).

    ``std = (max_std - min_std) * sigmoid(raw_std + 2) + min_std`` (DreamerV3's bounded normal; the
    ``+2`` starts the std near ``max_std``). Actions are ``a = tanh(u)``, ``u ~ N(mean, std)``,
    sampled with the reparameterisation trick so the actor objective (eq. 10) can backpropagate
    through the dynamics. The last dimension is the action dimension; log-probabilities and
    entropies are summed over it.

    :param mean: ``(..., A)`` pre-tanh mean (unbounded network output).
    :param raw_std: ``(..., A)`` unbounded network output mapped to the std.
    :param min_std: lower std bound (0.1 in the paper's configuration).
    :param max_std: upper std bound (1.0).
    """

    def __init__(
        self, mean: torch.Tensor, raw_std: torch.Tensor, min_std: float = 0.1, max_std: float = 1.0
    ) -> None:
        super().__init__(mean, raw_std, min_std, max_std)

    def _log_prob_pre_tanh(self, u: torch.Tensor) -> torch.Tensor:
        # Change of variables a = tanh(u): log pi(a) = log N(u) - log|da/du| = log N(u) - log(1 - a^2).
        return (self._gaussian_log_prob(u) - _log_one_minus_tanh_sq(u)).sum(-1)

    def rsample(self) -> torch.Tensor:
        """Reparameterised action ``tanh(mean + std * eps)`` of shape ``(..., A)``."""
        return torch.tanh(self.mean + self.std * torch.randn_like(self.mean))

    def sample_and_log_prob(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised action and its log-probability, computed from the pre-tanh sample.

        Using ``u`` directly avoids the precision loss of ``atanh`` near the action bounds.

        :return: ``(action (..., A), log_prob (...))``.
        """
        u = self.mean + self.std * torch.randn_like(self.mean)
        return torch.tanh(u), self._log_prob_pre_tanh(u)

    def log_prob(self, action: torch.Tensor) -> torch.Tensor:
        """Log-density of ``action`` in ``(-1, 1)^A`` with the tanh Jacobian correction.

        Actions are clipped to ``±(1 - 1e-6)`` before ``atanh`` so replayed actions lying on the
        bounds (e.g. expert actions in the actor-refresh term of eq. 10) stay finite.

        :param action: ``(..., A)`` actions.
        :return: ``(...)`` log-densities.
        """
        a = action.clamp(-_ATANH_LIMIT, _ATANH_LIMIT)
        return self._log_prob_pre_tanh(torch.atanh(a))

    def mode(self) -> torch.Tensor:
        """Deterministic action ``tanh(mean)`` (shape ``(..., A)``)."""
        return torch.tanh(self.mean)

    def entropy(self) -> torch.Tensor:
        """Entropy of the *pre-tanh* Gaussian, ``sum_i (0.5 * log(2 pi e) + log std_i)``.

        The squashed distribution has no closed-form entropy; its entropy equals this value plus
        ``E[log(1 - tanh(u)^2)] <= 0``, so this is an upper bound. As in DreamerV3 practice it is
        used for the ``eta * H[pi]`` bonus of eq. 10, where it only matters through the std.

        :return: ``(...)`` tensor.
        """
        return super().entropy()
