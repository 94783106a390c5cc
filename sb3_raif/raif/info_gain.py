"""Information-gain network ensemble (appendix D of the paper, eq. 12-13).

``N = preset.ig_members`` small MLPs ``p_omega_i(s_{t+1} | s_t, a_t)``, each mapping
``concat(feat_t, a_t)`` (``feat = concat(deter, flat one-hot stoch)`` of the world model) to a
diagonal Gaussian ``N(mu_i, sigma_i)`` over the *next* flattened one-hot stoch.

* Training (eq. 12): Gaussian negative log-likelihood of the stop-gradient world-model posterior
  ``s_{t+1}`` under every member, with the ensemble's own optimiser; inputs and targets are
  detached, so this loss never trains the world model. Pairs ``(s_t, a_t, s_{t+1})`` come from a
  replayed posterior sequence (:meth:`InfoGainEnsemble.training_batch`, boundary pairs dropped,
  or :meth:`InfoGainEnsemble.training_pairs` + ``loss(mask=...)`` without a host sync).
* Information gain (eq. 13), per imagined step:
  ``IG = mean_dims[ ent(std_i(s_i)) - mean_i ent(sigma_i) ]``, ``s_i ~ N(mu_i, sigma_i)`` (one
  reparameterised sample per member, Bessel-corrected std over members),
  ``ent(s) = ln(2 pi s^2) / 2 + 1 / 2``, minus its expected value ``-0.184`` (N = 4) when all
  members agree (``debias=True``, a constant: the IG is then ~0 on well-learnt transitions). It is
  differentiable with respect to ``feat`` and ``action`` (the actor minimises ``IG`` through the
  dynamics, eq. 7-10); the behaviour caller evaluates it inside
  :func:`~sb3_raif.common.networks.frozen` so the ensemble's weights get no gradient from the
  actor loss.

Differences from the authors' code (docs/raif.md lists them): sigma is *learned*, bounded to
``[min_std, max_std]`` (the ref fixed sigma = 1, which made the second entropy term constant).

Members are evaluated in one batched computation: the weights of layer ``l`` of all members are
stacked into one ``(N, in, out)`` parameter; the first layer (shared input) is one GEMM against the
members' weights laid side by side, later layers and the heads are one ``torch.bmm`` /
``torch.baddbmm`` each. The elementwise NLL and IG work on the ``(N, M, D)`` outputs runs in two
fused autograd functions with hand-written backward passes (checked by ``gradcheck`` in the
tests).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import nn

from sb3_raif.common import performance
from sb3_raif.common.mkl_vendor import mkl_fast_kernels
from sb3_raif.common.networks import trunc_normal_fan_avg_
from sb3_raif.common.presets import Preset
from sb3_raif.raif.world_model import tensors_to_floats

__all__ = ["InfoGainEnsemble", "gaussian_entropy_from_log_std"]

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def gaussian_entropy_from_log_std(log_std: torch.Tensor) -> torch.Tensor:
    """``ent(s) = ln(2 pi s^2) / 2 + 1 / 2`` (appendix D) from ``ln s``, elementwise."""
    return log_std + (_HALF_LOG_2PI + 0.5)


def _null_log_std_bias(members: int) -> float:
    """``E[ln(s / sigma)]`` of the Bessel-corrected sample std ``s`` of ``members`` iid normals.

    ``(N - 1) s^2 / sigma^2 ~ chi2(N - 1)``, so ``E[ln s^2 / sigma^2] = psi((N-1)/2) + ln(2/(N-1))``;
    half of it is the expected value of eq. 13's IG estimate when all members agree (-0.184 for
    N = 4).
    """
    k = members - 1
    digamma = float(torch.special.digamma(torch.tensor(k / 2.0, dtype=torch.float64)))
    return 0.5 * (digamma + math.log(2.0 / k))


def _bounded_std(raw: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """``lo + (hi - lo) * sigmoid(raw)`` without autograd (3 passes, one allocation)."""
    return torch.sigmoid(raw).mul_(hi - lo).add_(lo)


def _bounded_std_backward(grad_std: torch.Tensor, std: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """``grad_raw = grad_std * (std - lo) * (hi - std) / (hi - lo)`` (the sigmoid's derivative), in place."""
    return grad_std.mul_((std - lo).mul_(hi - std)).div_(hi - lo)


# The two functions below fuse the elementwise work on the ``(N, M, D)`` member outputs (4 x 8192 x
# 1024 floats for one tiny-preset imagination batch) into a few passes with hand-written backward
# formulas: plain autograd needs about 3x the passes, and ``Tensor.var(dim=0)`` is much slower than
# the unrolled member reduction used here (docs/speed.md).
class _GaussianNLL(torch.autograd.Function):
    """``nll = sum_d [z_d^2 / 2 + ln sigma_d] + D ln(2 pi) / 2``, ``z = (x - mu) / sigma`` (eq. 12).

    Inputs ``mean``, ``raw`` ``(N, M, D)``, ``target`` ``(M, D)`` (no gradient), the std bounds;
    outputs ``nll (N, M)`` and ``std (N, M, D)`` (not differentiable, for metrics).
    """

    @staticmethod
    def forward(ctx, mean, raw, target, lo, hi):  # type: ignore[override]
        std = _bounded_std(raw, lo, hi)
        inv = torch.reciprocal(std)
        z = (target - mean).mul_(inv)
        nll = 0.5 * torch.linalg.vecdot(z, z) + torch.log(std).sum(-1) + mean.shape[-1] * _HALF_LOG_2PI
        ctx.save_for_backward(z, inv, std)
        ctx.bounds = (lo, hi)
        ctx.mark_non_differentiable(std)
        return nll, std

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_nll, grad_std_unused):  # type: ignore[override]
        z, inv, std = ctx.saved_tensors
        lo, hi = ctx.bounds
        g = grad_nll.unsqueeze(-1)
        grad_mean = grad_raw = None
        if ctx.needs_input_grad[0]:
            grad_mean = (z * inv).mul_(g).neg_()  # d nll / d mu = -(x - mu) / sigma^2
        if ctx.needs_input_grad[1]:
            # d nll / d sigma = (1 - z^2) / sigma
            grad_std = torch.addcmul(torch.ones((), dtype=z.dtype, device=z.device), z, z, value=-1.0)
            grad_raw = _bounded_std_backward(grad_std.mul_(inv).mul_(g), std, lo, hi)
        return grad_mean, grad_raw, None, None, None


class _InfoGainPerDim(torch.autograd.Function):
    """``ig_d = ln std_i(s_i) - mean_i ln sigma_i`` per target dim (eq. 13 up to the ``ent``
    constants, which cancel), ``s_i = mu_i + sigma_i * noise_i``, Bessel-corrected std.

    Inputs ``mean``, ``raw``, ``noise`` ``(N, M, D)``, std bounds, variance floor; output ``(M, D)``.
    """

    @staticmethod
    def forward(ctx, mean, raw, noise, lo, hi, var_floor):  # type: ignore[override]
        n = mean.shape[0]
        std = _bounded_std(raw, lo, hi)
        centred = torch.addcmul(mean, std, noise)  # samples s_i
        centred.sub_(centred.mean(0, keepdim=True))
        var = centred[0].square()
        log_prod = std[0].clone()
        for i in range(1, n):  # reductions over the N members (unrolled: 5x faster than var(0))
            var.addcmul_(centred[i], centred[i])
            log_prod.mul_(std[i])
        var.div_(n - 1)
        if lo**n > 1e-30:  # prod_i sigma_i >= lo^N is safely representable: one log instead of N
            log_prod.log_()
        else:
            log_prod = torch.log(std).sum(0)
        out = 0.5 * torch.log(var.clamp(min=var_floor)) - log_prod / n
        ctx.save_for_backward(centred, var, std, noise)
        ctx.consts = (lo, hi, var_floor)
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):  # type: ignore[override]
        centred, var, std, noise = ctx.saved_tensors
        lo, hi, var_floor = ctx.consts
        n = centred.shape[0]
        # d (ln std(s)) / d s_i = (s_i - mean(s)) / ((N - 1) var); zero where the floor clamps.
        weight = (grad_out / var).div_(n - 1).masked_fill_(var <= var_floor, 0.0)
        grad_samples = centred * weight  # = grad of mu_i
        grad_raw = None
        if ctx.needs_input_grad[1]:
            # d/d sigma_i = d/d s_i * noise_i - 1 / (N sigma_i)
            grad_std = (grad_samples * noise).addcdiv_(grad_out.expand_as(std), std, value=-1.0 / n)
            grad_raw = _bounded_std_backward(grad_std, std, lo, hi)
        grad_mean = grad_samples if ctx.needs_input_grad[0] else None
        return grad_mean, grad_raw, None, None, None, None


def _head(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``x @ w + b`` of all members ``(N, m, D)``.

    Eager, one ``baddbmm``. Under ``torch.compile`` the bias is added after a plain ``bmm``, where
    Inductor fuses it into the elementwise kernel that follows: ``baddbmm`` first copies the
    broadcast bias into its whole output and its GEMM then accumulates onto it. Eager, the fused
    ``baddbmm`` stays the faster form (both measured in docs/speed.md).
    """
    if torch.compiler.is_compiling():
        return torch.bmm(x, w) + b
    return torch.baddbmm(b, x, w)


def _tanh_(x: torch.Tensor) -> torch.Tensor:
    """``tanh`` in place; eager on CPU, where MKL runs its generic code, as ``2 sigmoid(2x) - 1``.

    ATen hands a contiguous float ``tanh`` to MKL's vector math, which on an AMD CPU runs generic
    code (:mod:`sb3_raif.common.mkl_vendor`): there ``tanh`` is several times slower than
    ``sigmoid``, even with the four passes below, and the IG's chunk kernels apply it to every
    member mean. With MKL's own kernels (Intel CPUs, or the preload library) ``tanh`` is the faster
    one (docs/speed.md). The identity's float32 result differs from ``tanh`` by a few 1e-7 at most
    (absolute), six orders below the std floor. Inductor and CUDA keep ``tanh``.
    """
    if torch.compiler.is_compiling() or x.device.type != "cpu" or mkl_fast_kernels() is not False:
        return x.tanh_()
    return _tanh_identity_(x)


def _tanh_identity_(x: torch.Tensor) -> torch.Tensor:
    """``tanh(x) = 2 sigmoid(2x) - 1`` in place (four passes)."""
    return x.mul_(2.0).sigmoid_().mul_(2.0).sub_(1.0)


def _member_mean(x: torch.Tensor) -> torch.Tensor:
    """``x.mean(0)`` of the ``(N, m, D)`` member outputs as unrolled adds (``(m, D)``).

    ATen's reduction over the outer dimension (which zero-fills its output first) took about
    0.3 ms a chunk; with the adds eq. 13 takes 0.96-0.98 of its time (docs/speed.md). Under
    ``torch.compile`` both become the same fused loop.
    """
    total = x[0] + x[1]
    for i in range(2, x.shape[0]):
        total.add_(x[i])
    return total.div_(x.shape[0])


def _chunk_samples(
    x: torch.Tensor,
    noise: torch.Tensor,
    heads: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    lo: float,
    hi: float,
    tanh_mean: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Centred member samples, sigma, Bessel variance of one chunk ``(N, m, D)``, and the
    squashed means ``tanh(x @ w + b)`` (``None`` for a linear mean), which the backward needs."""
    w_mean, b_mean, w_std, b_std = heads
    n = x.shape[0]
    std = _head(x, w_std, b_std).sigmoid_().mul_(hi - lo).add_(lo)
    mean = _head(x, w_mean, b_mean)
    if tanh_mean:
        squashed = _tanh_(mean)
        centred = torch.addcmul(squashed, std, noise)  # samples s_i
    else:
        squashed, centred = None, mean.addcmul_(std, noise)
    centred.sub_(_member_mean(centred))
    var = centred[0].square()
    for i in range(1, n):  # unrolled member reduction (as in _InfoGainPerDim)
        var.addcmul_(centred[i], centred[i])
    return centred, std, var.div_(n - 1), squashed


def _chunk_info_gain(
    x, w_mean, b_mean, w_std, b_std, noise, lo: float, hi: float, var_floor: float, tanh_mean: bool
):
    """``mean_d ig_d`` ``(m,)`` of one chunk (eq. 13 from the hidden activations ``x (N, m, U)``)."""
    n = x.shape[0]
    _, std, var, _ = _chunk_samples(x, noise, (w_mean, b_mean, w_std, b_std), lo, hi, tanh_mean)
    log_prod = std[0].clone()
    for i in range(1, n):
        log_prod.mul_(std[i])
    if lo**n > 1e-30:  # prod_i sigma_i >= lo^N is representable: one log instead of N
        log_prod.log_()
    else:
        log_prod = torch.log(std).sum(0)
    return var.clamp_(min=var_floor).log_().mul_(0.5).sub_(log_prod, alpha=1.0 / n).mean(-1)


def _chunk_head_grads(
    x, w_mean, b_mean, w_std, b_std, noise, grad_out, lo: float, hi: float, var_floor: float, tanh_mean: bool
):
    """Gradients of ``sum(grad_out * mean_d ig_d)`` w.r.t. the heads' outputs ``(mean, raw)``
    (for a squashed mean: w.r.t. the linear output before the tanh)."""
    n, d = x.shape[0], w_mean.shape[-1]
    centred, std, var, squashed = _chunk_samples(x, noise, (w_mean, b_mean, w_std, b_std), lo, hi, tanh_mean)
    g = grad_out[:, None] / d  # d mean_d / d ig_d = 1 / D
    # As _InfoGainPerDim.backward: d ln std(s) / d s_i = centred_i / ((N - 1) var).
    weight = (g / var).div_(n - 1).masked_fill_(var <= var_floor, 0.0)
    grad_samples = centred.mul_(weight)
    grad_std = (grad_samples * noise).addcdiv_(g.expand_as(std[0]), std, value=-1.0 / n)
    # d s_i / d mu_i = 1; through the tanh, d mu / d (x w + b) = 1 - mu^2.
    grad_mean = grad_samples if squashed is None else grad_samples.mul_(1.0 - squashed.square())
    return grad_mean, _bounded_std_backward(grad_std, std, lo, hi)


def _chunk_grad_x(
    x, w_mean, b_mean, w_std, b_std, noise, grad_out, lo: float, hi: float, var_floor: float, tanh_mean: bool
):
    """Gradient w.r.t. the hidden activations ``x`` ``(N, m, U)`` of one chunk."""
    grad_mean, grad_raw = _chunk_head_grads(
        x, w_mean, b_mean, w_std, b_std, noise, grad_out, lo, hi, var_floor, tanh_mean
    )
    return _heads_backward(grad_mean, grad_raw, w_mean, w_std)


def _heads_backward(grad_mean, grad_raw, w_mean, w_std):
    """Gradient w.r.t. the heads' input ``x`` ``(N, m, U)`` from the gradients of their outputs."""
    return torch.baddbmm(torch.bmm(grad_mean, w_mean.transpose(1, 2)), grad_raw, w_std.transpose(1, 2))


_compiled_chunk_kernels: tuple | None = None


def _chunk_kernels(compiled: bool) -> tuple:
    """``(forward, grad_x)`` chunk functions, eager or through ``torch.compile``.

    Compiled, Inductor fuses the ~20 elementwise passes of a chunk into a few loops (docs/speed.md).
    """
    global _compiled_chunk_kernels
    if not compiled:
        return _chunk_info_gain, _chunk_grad_x
    if _compiled_chunk_kernels is None:
        _compiled_chunk_kernels = (
            torch.compile(_chunk_info_gain, dynamic=False),
            torch.compile(_chunk_grad_x, dynamic=False),
        )
    return _compiled_chunk_kernels


class _ChunkedInfoGain(torch.autograd.Function):
    """Heads and eq. 13 fused per chunk of states, so no ``(N, M, D)`` tensor but the noise is made.

    The same function as ``_heads`` followed by :class:`_InfoGainPerDim` and the mean over dims,
    computed ``chunk`` states at a time: a chunk's ``(N, chunk, D)`` member outputs stay in cache
    through the elementwise passes, and the backward recomputes them from the ``(N, M, U)``
    hidden activations instead of saving four ``(N, M, D)`` tensors (536 MB at the tiny preset).

    Inputs: hidden ``x (N, M, U)``, the head weights ``w_mean, b_mean, w_std, b_std``, the noise
    ``(N, M, D)``, std bounds, variance floor, whether the mean is squashed by a tanh, chunk size,
    whether to use the compiled chunk kernels (:func:`_chunk_kernels`; weight gradients always run
    eager). Output ``(M,)``: ``mean_d ig_d``.
    """

    @staticmethod
    def forward(ctx, x, w_mean, b_mean, w_std, b_std, noise, lo, hi, var_floor, tanh_mean, chunk, compiled):  # type: ignore[override]
        m = x.shape[1]
        heads = (w_mean, b_mean, w_std, b_std)
        forward_kernel, _ = _chunk_kernels(compiled)
        out = x.new_empty(m)
        for start in range(0, m, chunk):
            rows = slice(start, min(start + chunk, m))
            out[rows] = forward_kernel(x[:, rows], *heads, noise[:, rows], lo, hi, var_floor, tanh_mean)
        ctx.save_for_backward(x, w_mean, b_mean, w_std, b_std, noise)
        ctx.consts = (lo, hi, var_floor, tanh_mean, chunk, compiled)
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):  # type: ignore[override]
        x, w_mean, b_mean, w_std, b_std, noise = ctx.saved_tensors
        lo, hi, var_floor, tanh_mean, chunk, compiled = ctx.consts
        heads = (w_mean, b_mean, w_std, b_std)
        m = x.shape[1]
        need_x, need_w = ctx.needs_input_grad[0], any(ctx.needs_input_grad[1:5])
        grad_x = torch.empty_like(x) if need_x else None
        grads_w = [torch.zeros_like(p) for p in heads] if need_w else None
        _, grad_x_kernel = _chunk_kernels(compiled and not need_w)
        for start in range(0, m, chunk):
            rows = slice(start, min(start + chunk, m))
            x_c, noise_c, g = x[:, rows], noise[:, rows], grad_out[rows]
            if grads_w is None:
                assert grad_x is not None
                grad_x[:, rows] = grad_x_kernel(x_c, *heads, noise_c, g, lo, hi, var_floor, tanh_mean)
                continue
            grad_mean, grad_raw = _chunk_head_grads(x_c, *heads, noise_c, g, lo, hi, var_floor, tanh_mean)
            if grad_x is not None:
                grad_x[:, rows] = _heads_backward(grad_mean, grad_raw, w_mean, w_std)
            x_t = x_c.transpose(1, 2)
            grads_w[0].baddbmm_(x_t, grad_mean)
            grads_w[1].add_(grad_mean.sum(1, keepdim=True))
            grads_w[2].baddbmm_(x_t, grad_raw)
            grads_w[3].add_(grad_raw.sum(1, keepdim=True))
        gw: list[torch.Tensor | None] = [None] * 4
        if grads_w is not None:
            gw = [g if need else None for g, need in zip(grads_w, ctx.needs_input_grad[1:5])]
        return (grad_x, *gw, None, None, None, None, None, None, None)


#: States per chunk of :class:`_ChunkedInfoGain` (``4 x 256 x 1024`` floats, 4 MB, per member
#: output): of 32 to 1,024 states per chunk, 256 was fastest compiled and eager (docs/speed.md).
IG_CHUNK = 256


class InfoGainEnsemble(nn.Module):
    """Ensemble of ``N`` Gaussian next-latent predictors for the information gain (eq. 12-13).

    Member ``i``: ``ig_layers`` blocks ``Linear (no bias) -> LayerNorm -> SiLU`` of ``ig_units``
    (as :class:`~sb3_raif.common.networks.MLP`), then two linear heads, ``mu = tanh(.)`` (the
    authors' normal heads; ``mean_act="identity"`` leaves it linear) and ``raw`` with
    ``sigma = min_std + (max_std - min_std) * sigmoid(raw)`` and ``+2`` added to the initial raw
    bias (the bounded std of :class:`~sb3_raif.common.distributions.BoundedTanhNormal`: sigma
    starts near ``max_std``, so the IG starts small instead of being dominated by random-init
    disagreement). Members are
    initialised independently (``nn.Linear``'s default uniform ``+-1/sqrt(fan_in)``), which is
    what makes them disagree off the data.

    :param feat_dim: world-model feature size F (``deter + stoch * classes``).
    :param action_dim: action size A.
    :param target_dim: size D of the predicted next latent (``stoch * classes``).
    :param preset: ``ig_members`` (N >= 2), ``ig_layers``, ``ig_units``, ``norm_eps``.
    :param min_std: lower bound of the learned sigma (0.1).
    :param max_std: upper bound of the learned sigma (1.0).
    :param debias: subtract :func:`_null_log_std_bias` (``E[ln(s/sigma)]``, -0.184 for N = 4) from
        the IG so that it is zero in expectation where all members agree; the std over N members
        of one sample each is a noisy, downward-biased estimate even with Bessel's correction. A
        constant shift: it changes no gradient, only the level of ``G``. ``False`` gives eq. 13
        literally.
    :param var_floor: lower clamp of the sample variance over members before its log (numerical
        safety; the gradient is zero where it clamps).
    :param mean_act: the members' mean ``mu``: ``"tanh"`` of the linear head (the authors' normal
        heads; ``(-1, 1)`` covers a one-hot target) or ``"identity"`` (the linear head itself).
    """

    def __init__(
        self,
        feat_dim: int,
        action_dim: int,
        target_dim: int,
        preset: Preset,
        min_std: float = 0.1,
        max_std: float = 1.0,
        debias: bool = True,
        var_floor: float = 1e-8,
        mean_act: str = "tanh",
    ) -> None:
        super().__init__()
        if not 0.0 < min_std <= max_std:
            raise ValueError(f"need 0 < min_std <= max_std, got {min_std}, {max_std}")
        members = int(preset.ig_members)
        if members < 2:
            raise ValueError(f"the information gain needs ig_members >= 2, got {members}")
        self.feat_dim = int(feat_dim)
        self.action_dim = int(action_dim)
        self.target_dim = int(target_dim)
        self.members = members
        self.min_std = float(min_std)
        self.max_std = float(max_std)
        self.norm_eps = preset.norm_eps
        self.debias = bool(debias)
        self.log_std_bias = _null_log_std_bias(members) if debias else 0.0
        self.var_floor = float(var_floor)
        if mean_act not in ("tanh", "identity"):
            raise ValueError(f"mean_act must be 'tanh' or 'identity', got {mean_act!r}")
        self.mean_act = mean_act
        self.tanh_mean = mean_act == "tanh"
        layers, units = int(preset.ig_layers), int(preset.ig_units)
        self.hidden_layers = layers
        in_dim = self.feat_dim + self.action_dim
        self.w_hidden = nn.ParameterList()
        self.norm_weight = nn.ParameterList()
        self.norm_bias = nn.ParameterList()
        if layers > 0:
            # Layer 0, split into the feat and action parts of W [feat; action] (no concat copy).
            self.w_feat = nn.Parameter(torch.empty(members, self.feat_dim, units))
            self.w_action = nn.Parameter(torch.empty(members, self.action_dim, units))
            self._init_uniform([self.w_feat, self.w_action], in_dim)
            # Layers 1 .. L-1: one (N, U, U) stack each; LayerNorm affines (N, U) per layer.
            for _ in range(layers - 1):
                w = nn.Parameter(torch.empty(members, units, units))
                self._init_uniform([w], units)
                self.w_hidden.append(w)
            for _ in range(layers):
                self.norm_weight.append(nn.Parameter(torch.ones(members, units)))
                self.norm_bias.append(nn.Parameter(torch.zeros(members, units)))
            head_in = units
        else:
            head_in = in_dim
        # Output heads (with bias): mu and the raw std of the D target dims, kept as two stacks
        # so no split / cat of a (N, M, 2D) tensor is needed.
        d = self.target_dim
        self.w_mean = nn.Parameter(torch.empty(members, head_in, d))
        self.b_mean = nn.Parameter(torch.empty(members, 1, d))
        self.w_std = nn.Parameter(torch.empty(members, head_in, d))
        self.b_std = nn.Parameter(torch.empty(members, 1, d))
        self._init_uniform([self.w_mean, self.b_mean, self.w_std, self.b_std], head_in)
        with torch.no_grad():
            # +2 of DreamerV3's bounded std, folded into the bias: sigma starts near max_std.
            self.b_std.add_(2.0)

    def init_trunc_normal_(self) -> None:
        """The authors' initialiser for the members (see
        :func:`~sb3_raif.common.networks.trunc_normal_fan_avg_`): each layer's weights over its fans,
        zero biases; the std head's bias keeps the +2 of the bounded std."""
        in_dim = self.feat_dim + self.action_dim
        units = self.w_mean.shape[1]  # the heads' input: the hidden width when there are hidden layers
        if self.hidden_layers > 0:
            for w in (self.w_feat, self.w_action):
                trunc_normal_fan_avg_(w, in_dim, units)
            for w in self.w_hidden:
                trunc_normal_fan_avg_(w, units, units)
        for w in (self.w_mean, self.w_std):
            trunc_normal_fan_avg_(w, w.shape[1], self.target_dim)
        with torch.no_grad():
            self.b_mean.zero_()
            self.b_std.fill_(2.0)

    @staticmethod
    def _init_uniform(params: list[nn.Parameter], fan_in: int) -> None:
        bound = 1.0 / math.sqrt(max(fan_in, 1))
        with torch.no_grad():
            for p in params:
                p.uniform_(-bound, bound)

    # ------------------------------------------------------------------ forward
    def _norm_act(self, x: torch.Tensor, layer: int) -> torch.Tensor:
        """Per-member LayerNorm (affine ``(N, U)``) and SiLU of ``x`` ``(N, M, U)``."""
        x = F.layer_norm(x, x.shape[-1:], eps=self.norm_eps)
        x = torch.addcmul(self.norm_bias[layer][:, None], x, self.norm_weight[layer][:, None])
        return F.silu(x)

    def _heads(
        self, feat: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[int, ...]]:
        """``(mean, raw_std)`` of all members, each ``(N, M, D)``, and the leading shape."""
        x, lead = self._hidden(feat, action)
        return self._mean(x), torch.baddbmm(self.b_std, x, self.w_std), lead

    def _mean(self, x: torch.Tensor) -> torch.Tensor:
        """The members' mean ``mu`` ``(N, M, D)`` from their last hidden activations (``mean_act``)."""
        mean = torch.baddbmm(self.b_mean, x, self.w_mean)
        return torch.tanh(mean) if self.tanh_mean else mean

    def _hidden(self, feat: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, tuple[int, ...]]:
        """Last hidden activation of all members ``(N, M, U)`` (the heads' input), and the leading shape."""
        lead = tuple(feat.shape[:-1])
        if tuple(action.shape[:-1]) != lead:
            raise ValueError(f"feat {tuple(feat.shape)} and action {tuple(action.shape)} leading dims differ")
        if feat.shape[-1] != self.feat_dim or action.shape[-1] != self.action_dim:
            raise ValueError(
                f"expected feat (..., {self.feat_dim}) and action (..., {self.action_dim}), "
                f"got {tuple(feat.shape)} and {tuple(action.shape)}"
            )
        n = self.members
        x_feat = feat.reshape(-1, self.feat_dim)
        x_action = action.reshape(-1, self.action_dim).to(x_feat.dtype)
        m = x_feat.shape[0]
        if self.hidden_layers > 0:
            units = self.w_feat.shape[-1]
            # Layer 0 of all members as one GEMM: (M, F) @ (F, N*U) -> (M, N, U) -> (N, M, U).
            w_feat = self.w_feat.permute(1, 0, 2).reshape(self.feat_dim, n * units)
            w_action = self.w_action.permute(1, 0, 2).reshape(self.action_dim, n * units)
            x = torch.addmm(x_feat @ w_feat, x_action, w_action).reshape(m, n, units).transpose(0, 1)
            x = self._norm_act(x, 0)
            for i, w in enumerate(self.w_hidden):
                x = self._norm_act(torch.bmm(x, w), i + 1)
        else:
            x = torch.cat([x_feat, x_action], dim=-1).expand(n, m, -1)
        return x, lead

    def forward(self, feat: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Predicted next-latent Gaussians of every member.

        :param feat: ``(..., F)`` model features ``concat(deter, flat stoch)``.
        :param action: ``(..., A)`` actions taken at those states.
        :return: ``(mean, std)``, each ``(N_members, ..., D)``; ``std`` in ``[min_std, max_std]``.
        """
        mean, raw, lead = self._heads(feat, action)
        std = self.min_std + (self.max_std - self.min_std) * torch.sigmoid(raw)
        shape = (self.members, *lead, self.target_dim)
        return mean.reshape(shape), std.reshape(shape)

    # ------------------------------------------------------------------ training (eq. 12)
    def training_pairs(
        self,
        post: Mapping[str, torch.Tensor],
        action: torch.Tensor,
        is_first: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """All ``(s_t, a_t, s_{t+1})`` pairs of a posterior sequence with a validity mask (no sync).

        Buffer row format: row ``t`` holds ``o_t`` and the action ``a_{t-1}`` that *led to* it, so
        the action taken at ``s_t`` is ``action[:, t + 1]``. A pair is invalid where row ``t + 1``
        starts an episode (``is_first``): ``s_{t+1}`` then belongs to another episode (and its
        stored action is the zero placeholder).

        :param post: world-model posterior ``(B, T, ...)`` with ``deter`` and ``stoch``.
        :param action: ``(B, T, A)`` buffer actions.
        :param is_first: ``(B, T)`` reset flags.
        :return: ``(feat (B, T-1, F), action (B, T-1, A), target (B, T-1, D), valid (B, T-1) bool)``,
            all detached.
        """
        deter, stoch = post["deter"].detach(), post["stoch"].detach()
        if deter.dim() != 3 or action.dim() != 3 or is_first.dim() != 2:
            raise ValueError(
                f"expected (B, T, ...) inputs, got deter {tuple(deter.shape)}, action "
                f"{tuple(action.shape)}, is_first {tuple(is_first.shape)}"
            )
        feat = torch.cat([deter[:, :-1], stoch[:, :-1].flatten(-2)], dim=-1)
        target = stoch[:, 1:].flatten(-2)
        valid = ~is_first[:, 1:].to(torch.bool)
        return feat, action[:, 1:].detach(), target, valid

    def training_batch(
        self,
        post: Mapping[str, torch.Tensor],
        action: torch.Tensor,
        is_first: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Flattened ``(s_t, a_t, s_{t+1})`` training pairs with episode-boundary pairs *dropped*.

        See :meth:`training_pairs` for the alignment. Dropping is a boolean index (one small
        device-to-host sync for the count); use :meth:`training_pairs` and ``loss(..., mask=valid)``
        for a sync-free variant with the same result.

        :param post: world-model posterior ``(B, T, ...)``.
        :param action: ``(B, T, A)`` buffer actions (row ``t`` = the action that led to ``o_t``).
        :param is_first: ``(B, T)`` reset flags.
        :return: ``(feat (P, F), action (P, A), target (P, D))``, ``P`` = number of valid pairs
            (at most ``B * (T - 1)``), row-major over ``(b, t)``.
        """
        feat, act, target, valid = self.training_pairs(post, action, is_first)
        return feat[valid], act[valid], target[valid]

    def loss(
        self,
        feat: torch.Tensor,
        action: torch.Tensor,
        target: torch.Tensor,
        mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Gaussian NLL of ``target`` under every member (eq. 12), on detached inputs.

        ``nll = sum_d [ (x_d - mu_d)^2 / (2 sigma_d^2) + ln sigma_d + ln(2 pi) / 2 ]`` per member
        and pair, averaged over members and pairs (over the ``mask``-ed pairs when given).

        :param feat: ``(..., F)`` features of ``s_t``.
        :param action: ``(..., A)`` actions ``a_t``.
        :param target: ``(..., D)`` flattened next stoch ``s_{t+1}``.
        :param mask: optional ``(...)`` 0/1 (or bool) pair weights, e.g. ``valid`` of
            :meth:`training_pairs`.
        :return: ``(loss, {"ig/nll": ..., "ig/std": mean sigma})``.
        """
        feat, action, target = feat.detach(), action.detach(), target.detach()
        mean, raw, lead = self._heads(feat, action)
        target = target.reshape(-1, self.target_dim).to(mean.dtype)
        if target.shape[0] != mean.shape[1]:
            raise ValueError(f"target {tuple(target.shape)} does not match the inputs' leading dims {lead}")
        nll, std = _GaussianNLL.apply(mean, raw, target, self.min_std, self.max_std)  # (N, M)
        if mask is None:
            loss = nll.mean()
            mean_std = std.mean()
        else:
            weight = mask.detach().reshape(-1).to(nll.dtype)
            count = weight.sum().clamp(min=1.0) * self.members
            loss = (nll * weight).sum() / count
            mean_std = (std.mean(-1) * weight).sum() / count
        metrics = tensors_to_floats({"ig/nll": loss.detach(), "ig/std": mean_std})
        return loss, metrics

    # ------------------------------------------------------------------ information gain (eq. 13)
    def info_gain(
        self,
        feat: torch.Tensor,
        action: torch.Tensor,
        noise: torch.Tensor | None = None,
        fused: bool = False,
        compiled: bool = False,
    ) -> torch.Tensor:
        """Information gain per step (eq. 13), differentiable w.r.t. ``feat`` and ``action``.

        ``IG = mean_d[ ent(std_i(s_{i,d})) - mean_i ent(sigma_{i,d}) ] - bias`` with one
        reparameterised sample ``s_i = mu_i + sigma_i * eps_i`` per member; the std over members
        is the *unbiased* (Bessel, ``N - 1``) one, since with ``N = 4`` members the biased std
        would shrink the spread by ``sqrt(3/4)``; ``bias`` is ``E[ln(s/sigma)]`` of that estimate
        when all members agree (``debias=True``, see the class docstring; 0 otherwise). The
        ``ln(2 pi) / 2 + 1 / 2`` constants of ``ent`` cancel in the difference. The sample
        variance is clamped below at ``var_floor`` before the log (no ``sqrt`` is taken, so its
        gradient stays finite). Call it inside :func:`~sb3_raif.common.networks.frozen` (``self``)
        to keep the actor's loss out of the ensemble's weights.

        :param feat: ``(..., F)`` features of ``s_t``.
        :param action: ``(..., A)`` actions ``a_t``.
        :param noise: the standard normal ``eps`` ``(N, M, D)`` (``M`` = the flattened leading
            dims); ``None`` draws it here (``torch.randn``, or with ``fused`` the multi-threaded
            :func:`~sb3_raif.common.performance.randn`).
        :param fused: compute heads and eq. 13 chunk by chunk (:class:`_ChunkedInfoGain`, about
            1.2x faster on CPU, far less memory); the same function and gradients as the
            reference path (``False``) for the same noise, up to float rounding.
        :param compiled: with ``fused``, run the chunk kernels through ``torch.compile`` (the
            first call compiles for a few seconds; 1.6x faster IG on CPU).
        :return: ``(...)`` information gain.
        """
        x, lead = self._hidden(feat, action)
        shape = self.noise_shape(x.shape[1])
        if noise is None:  # one sample per member and dim
            draw = performance.randn if fused else torch.randn
            noise = draw(shape, dtype=x.dtype, device=x.device)
        elif tuple(noise.shape) != shape:
            raise ValueError(f"noise must have shape {shape}, got {tuple(noise.shape)}")
        noise = noise.to(x.dtype)
        if fused:
            ig = _ChunkedInfoGain.apply(
                x, self.w_mean, self.b_mean, self.w_std, self.b_std, noise,
                self.min_std, self.max_std, self.var_floor, self.tanh_mean, IG_CHUNK, compiled,
            )  # fmt: skip
        else:
            mean = self._mean(x)
            raw = torch.baddbmm(self.b_std, x, self.w_std)
            ig = _InfoGainPerDim.apply(mean, raw, noise, self.min_std, self.max_std, self.var_floor).mean(-1)
        return (ig - self.log_std_bias).reshape(lead)

    def noise_shape(self, states: int) -> tuple[int, int, int]:
        """Shape ``(N, M, D)`` of the noise :meth:`info_gain` needs for ``states`` states."""
        return (self.members, int(states), self.target_dim)
