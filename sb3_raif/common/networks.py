"""Neural building blocks of the R-AIF world model (eq. 3-4 of the paper, after DreamerV3).

* :class:`MLP`: ``Linear -> LayerNorm -> SiLU`` blocks with an optional output layer.
* :class:`LayerNormGRUCell`: DreamerV3's GRU (one linear layer on ``concat(input, h)``, LayerNorm,
  update-gate bias -1), the deterministic path ``h_t`` of the RSSM.
* :class:`ConvEncoder` / :class:`ConvDecoder`: stride-2 4x4 convolutions, depth doubling per
  stage, channel LayerNorm + SiLU; pixels in ``[-1, 1]``.
* :class:`MultiEncoder` / :class:`MultiDecoder`: dict observations. All cameras are concatenated
  along channels into one conv encoder (the ref feeds 9 channels for 3 cameras); vectors are
  concatenated, symlog'd and fed to an MLP; the embedding is the concatenation of both parts.
* :func:`frozen`: context manager switching off ``requires_grad`` of modules (used to keep the
  actor loss out of the world model and the critic, see :mod:`sb3_raif.raif.behavior`).
* :func:`init_trunc_normal_`: the authors' (DreamerV3's) weight initialiser for every layer of a
  module, ``RAIFPolicy(weight_init="trunc_normal")``.

Conv work always runs on one flattened batch: leading dimensions ``(B, T, ...)`` are folded into
one before the convolutions and restored after. Convolutions run in ``channels_last`` memory
format, so the channel LayerNorm is a contiguous last-dimension LayerNorm without copies.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator, Mapping
from typing import TYPE_CHECKING, Any

import torch
import torch.nn.functional as F
from torch import nn

from sb3_raif.common.distributions import symexp, symlog

if TYPE_CHECKING:  # pragma: no cover
    from sb3_raif.common.presets import Preset

__all__ = [
    "MLP",
    "ChannelLayerNorm",
    "ConvDecoder",
    "ConvEncoder",
    "LayerNormGRUCell",
    "MultiDecoder",
    "MultiEncoder",
    "conv_stages",
    "frozen",
    "images_to_float",
    "init_trunc_normal_",
    "trunc_normal_fan_avg_",
]

#: ``RAIFPolicy(weight_init=...)``: PyTorch's layer defaults, or the authors' initialiser
WEIGHT_INITS = ("torch", "trunc_normal")
#: std of a standard normal truncated to [-2, 2]: dividing by it gives the kept values unit variance
_TRUNCATED_STD = 0.87962566103423978


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
@contextlib.contextmanager
def frozen(*modules: nn.Module | None) -> Iterator[None]:
    """Temporarily set ``requires_grad=False`` on every parameter of ``modules``.

    Tensors computed inside the block still carry gradients with respect to their *inputs*
    (e.g. the actor's actions flowing through the world-model dynamics, eq. 10), but the graph
    holds no edge to these parameters, so a later ``backward()`` can neither accumulate into
    their ``.grad`` nor waste time computing weight gradients. The original flags are restored on
    exit (nesting is safe). Cost: one Python loop over the parameter tensors (no tensor work).

    :param modules: modules to freeze; ``None`` entries are skipped.
    """
    params = [p for m in modules if m is not None for p in m.parameters()]
    flags = [p.requires_grad for p in params]
    try:
        for p in params:
            p.requires_grad_(False)
        yield
    finally:
        for p, flag in zip(params, flags):
            p.requires_grad_(flag)


def images_to_float(images: torch.Tensor) -> torch.Tensor:
    """Map uint8 pixels ``[0, 255]`` to float ``[-1, 1]``; float input is returned unchanged.

    Float tensors are taken as already converted (this is how the world model converts a batch
    once and reuses it as both the encoder input and the decoder's MSE target).

    :param images: ``(..., C, H, W)`` uint8 or float tensor.
    :return: float32 tensor of the same shape.
    """
    if images.dtype == torch.uint8:
        return images.to(torch.float32).mul_(2.0 / 255.0).sub_(1.0)
    if not images.is_floating_point():
        raise TypeError(f"images must be uint8 or floating point, got {images.dtype}")
    return images


def conv_stages(height: int, width: int, min_res: int) -> int:
    """Number of stride-2 stages: halve while both sides exceed ``min_res`` and are even.

    64 -> 4 takes 4 stages, 32 -> 4 three, 128 -> 4 five; 48 -> 3 four (48, 24, 12, 6, 3).

    :param height: image height.
    :param width: image width.
    :param min_res: resolution at which to stop (``Preset.cnn_min_res``).
    :return: number of stages (>= 1).
    :raises ValueError: when the image cannot be halved even once.
    """
    stages, h, w = 0, height, width
    while h > min_res and w > min_res and h % 2 == 0 and w % 2 == 0:
        h, w, stages = h // 2, w // 2, stages + 1
    if stages == 0:
        raise ValueError(
            f"Image size {height}x{width} cannot be halved down towards cnn_min_res={min_res}: "
            "use even sizes larger than cnn_min_res, e.g. 64x64 (any multiple of 16 works)"
        )
    return stages


class ChannelLayerNorm(nn.Module):
    """LayerNorm over the channel dimension of an ``(N, C, H, W)`` tensor (DreamerV3 conv norm).

    With ``channels_last`` input the permutation to ``(N, H, W, C)`` is a contiguous view, so no
    copy is made.

    :param channels: number of channels C.
    :param eps: LayerNorm epsilon.
    """

    def __init__(self, channels: int, eps: float = 1e-3) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(channels, eps=eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """:param x: ``(N, C, H, W)``. :return: same shape."""
        return self.norm(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


# ----------------------------------------------------------------------------------------------
# MLP and GRU
# ----------------------------------------------------------------------------------------------
class CompiledMethods:
    """Mixin for modules whose methods can run through ``torch.compile`` (``compile_networks``).

    :meth:`_compiled_fn` compiles a bound method on first use and keeps it in a plain dict
    outside the module tree, so ``state_dict`` keys and saving are unchanged; it is never
    pickled (rebuilt on demand after loading or copying). Shapes are static: a new input shape
    compiles a new graph.
    """

    _compiled: dict[str, Callable[..., Any]] | None = None

    def _compiled_fn(self, name: str) -> Callable[..., Any]:
        if self._compiled is None:
            self._compiled = {}
        fn = self._compiled.get(name)
        if fn is None:
            fn = self._compiled[name] = torch.compile(getattr(self, name), dynamic=False)
        return fn

    def __getstate__(self) -> dict[str, Any]:
        state = dict(super().__getstate__())  # type: ignore[misc, call-overload]
        state["_compiled"] = None  # compiled graphs are rebuilt on demand, never pickled
        return state


class MLP(nn.Module):
    """``layers`` blocks of ``Linear -> LayerNorm -> SiLU`` and an optional output ``Linear``.

    Hidden linears have no bias (the LayerNorm's bias takes its place, as in DreamerV3).

    :param in_dim: input size.
    :param layers: number of hidden blocks (0: the hidden part is the identity).
    :param units: hidden width.
    :param out_dim: size of the output layer; ``None`` returns the last hidden activation.
    :param zero_init_output: zero the output layer (DreamerV3's reward head and critic start by
        predicting 0 for every input).
    :param symlog_inputs: apply :func:`symlog` to the input first (vector observations).
    :param norm_eps: LayerNorm epsilon.
    """

    def __init__(
        self,
        in_dim: int,
        layers: int,
        units: int,
        out_dim: int | None = None,
        zero_init_output: bool = False,
        symlog_inputs: bool = False,
        norm_eps: float = 1e-3,
    ) -> None:
        super().__init__()
        self.in_dim = in_dim
        self.symlog_inputs = symlog_inputs
        blocks: list[nn.Module] = []
        dim = in_dim
        for _ in range(layers):
            blocks += [nn.Linear(dim, units, bias=False), nn.LayerNorm(units, eps=norm_eps), nn.SiLU()]
            dim = units
        self.hidden = nn.Sequential(*blocks)
        self.out: nn.Linear | None = None
        if out_dim is not None:
            self.out = nn.Linear(dim, out_dim)
            if zero_init_output:
                nn.init.zeros_(self.out.weight)
                nn.init.zeros_(self.out.bias)
            dim = out_dim
        self.out_dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """:param x: ``(..., in_dim)``. :return: ``(..., out_dim)``."""
        if self.symlog_inputs:
            x = symlog(x)
        x = self.hidden(x)
        if self.out is not None:
            x = self.out(x)
        return x


class LayerNormGRUCell(nn.Module):
    """DreamerV3's GRU cell: the deterministic recurrent state ``h_t`` of the RSSM (eq. 3).

    ``[r, c, u] = LayerNorm(W [x, h])``, ``r = sigmoid(r)``, ``c = tanh(r * c)``,
    ``u = sigmoid(u - 1)``, ``h' = u * c + (1 - u) * h``. The -1 biases the update gate towards
    keeping the previous state.

    :param input_size: size of ``x``.
    :param hidden_size: size of ``h``.
    :param norm_eps: LayerNorm epsilon.
    """

    def __init__(self, input_size: int, hidden_size: int, norm_eps: float = 1e-3) -> None:
        super().__init__()
        self.input_size = input_size
        self.hidden_size = hidden_size
        self.linear = nn.Linear(input_size + hidden_size, 3 * hidden_size, bias=False)
        self.norm = nn.LayerNorm(3 * hidden_size, eps=norm_eps)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """:param x: ``(N, input_size)``. :param h: ``(N, hidden_size)``. :return: new ``h``."""
        parts = self.norm(self.linear(torch.cat([x, h], dim=-1)))
        reset, cand, update = parts.chunk(3, dim=-1)
        cand = torch.tanh(torch.sigmoid(reset) * cand)
        update = torch.sigmoid(update - 1.0)
        return update * cand + (1.0 - update) * h


# ----------------------------------------------------------------------------------------------
# convolutional encoder / decoder
# ----------------------------------------------------------------------------------------------
#: Batches of at most this many frames, without gradients on CPU (acting), run the encoder as
#: matrix products (:meth:`ConvEncoder._forward_gemm`): faster for 1-4 frames, slower from 16 on
#: (docs/speed.md).
GEMM_MAX_BATCH = 4


class ConvEncoder(nn.Module):
    """Stride-2 4x4 convolutions from ``H x W`` down to ``cnn_min_res`` (DreamerV3 / ref encoder).

    Stage ``i`` has ``depth * 2**i`` channels followed by channel LayerNorm and SiLU. uint8 input
    is converted to ``[-1, 1]`` once, inside; float input is taken as already converted.

    :param in_channels: input channels (3 per camera).
    :param height: input height.
    :param width: input width.
    :param depth: channels of the first stage (``Preset.cnn_depth``).
    :param min_res: resolution at which halving stops (``Preset.cnn_min_res``).
    :param norm_eps: LayerNorm epsilon.
    """

    def __init__(
        self, in_channels: int, height: int, width: int, depth: int, min_res: int = 4, norm_eps: float = 1e-3
    ) -> None:
        super().__init__()
        self.input_shape = (in_channels, height, width)
        self.stages = conv_stages(height, width, min_res)
        layers: list[nn.Module] = []
        channels = in_channels
        for i in range(self.stages):
            out = depth * 2**i
            layers += [
                nn.Conv2d(channels, out, 4, stride=2, padding=1, bias=False),
                ChannelLayerNorm(out, norm_eps),
                nn.SiLU(),
            ]
            channels = out
        # Channels-last kernels: what oneDNN's channels-last convolutions read, and a view as the
        # (C_out, kh * kw * C_in) matrix of :meth:`_forward_gemm` (state_dict values unchanged).
        self.layers = nn.Sequential(*layers).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        self.out_channels = channels
        self.out_res = (height >> self.stages, width >> self.stages)
        self.out_dim = channels * self.out_res[0] * self.out_res[1]

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """:param images: ``(..., C, H, W)`` uint8 or float in ``[-1, 1]``.

        :return: ``(..., out_dim)`` embedding.
        """
        if tuple(images.shape[-3:]) != self.input_shape:
            raise ValueError(f"ConvEncoder expects (..., {self.input_shape}), got {tuple(images.shape)}")
        batch = images.shape[:-3]
        x = images_to_float(images.reshape(-1, *self.input_shape))
        if x.shape[0] <= GEMM_MAX_BATCH and not torch.is_grad_enabled() and x.device.type == "cpu":
            return self._forward_gemm(x).reshape(*batch, self.out_dim)
        x = self.layers(x.contiguous(memory_format=torch.channels_last))
        # (N, C, h, w) channels_last -> (N, h, w, C) is a contiguous view: flatten without a copy.
        return x.permute(0, 2, 3, 1).reshape(*batch, self.out_dim)

    def _forward_gemm(self, x: torch.Tensor) -> torch.Tensor:
        """The same network as :attr:`layers` for a few frames without gradients (acting).

        Channels last throughout: each convolution is a strided view of the padded
        ``(N, H, W, C)`` map (one copy into ``(N * h * w, kh * kw * C)`` rows) times the
        transposed kernel, and the channel LayerNorm a last-dimension LayerNorm of the product;
        kernel size, stride and padding are read from each ``Conv2d``, the activation is the
        stage's own module. The kernels are stored channels-last, so the kernel matrix is a view
        of the weight: no copy per call, and nothing cached that could go stale when an optimiser
        updates the weights in place. For one frame the oneDNN convolutions cost more in setup
        than in arithmetic (docs/speed.md).

        :param x: ``(N, C, H, W)`` float in ``[-1, 1]``.
        :return: ``(N, out_dim)``, as :meth:`forward`.
        """
        h = x.permute(0, 2, 3, 1)
        n = h.shape[0]
        modules = list(self.layers)
        for conv, norm, act in zip(modules[0::3], modules[1::3], modules[2::3]):
            assert isinstance(conv, nn.Conv2d) and isinstance(norm, ChannelLayerNorm)
            assert conv.dilation == (1, 1) and conv.groups == 1 and conv.bias is None
            (kh, kw), (sh, sw) = conv.kernel_size, conv.stride
            assert not isinstance(conv.padding, str)  # int pairs: the encoder never pads "same"
            ph, pw = conv.padding
            height, width, channels = h.shape[1:]
            padded = F.pad(h, (0, 0, pw, pw, ph, ph))
            s = padded.stride()
            rows, cols = (height + 2 * ph - kh) // sh + 1, (width + 2 * pw - kw) // sw + 1
            # (n, rows, cols, kh, kw, C): window (i, j) starts at (sh * i, sw * j) of the padded map
            shape = (n, rows, cols, kh, kw, channels)
            windows = padded.as_strided(shape, (s[0], sh * s[1], sw * s[2], s[1], s[2], s[3]))
            # the channels-last kernel (C_out, kh, kw, C_in) as a (C_out, kh * kw * C_in) view
            kernel = conv.weight.permute(0, 2, 3, 1).reshape(conv.out_channels, kh * kw * channels)
            y = windows.reshape(n * rows * cols, kh * kw * channels) @ kernel.t()
            ln = norm.norm
            y = act(F.layer_norm(y, ln.normalized_shape, ln.weight, ln.bias, ln.eps))
            h = y.reshape(n, rows, cols, -1)
        return h.reshape(n, self.out_dim)


class ConvDecoder(nn.Module):
    """Mirror of :class:`ConvEncoder`: ``Linear`` to the smallest map, then 4x4 stride-2
    transposed convolutions halving the depth, the last one to the image channels (no norm).

    Outputs images in the ``[-1, 1]`` space of the encoder input (the MSE target uses the same
    scaling), unbounded.

    :param feat_dim: input feature size (``deter + stoch * classes``).
    :param out_channels: output channels (all cameras).
    :param height: output height.
    :param width: output width.
    :param depth: ``Preset.cnn_depth`` (the first decoder map has ``depth * 2**(stages - 1)``).
    :param min_res: ``Preset.cnn_min_res``.
    :param norm_eps: LayerNorm epsilon.
    """

    def __init__(
        self,
        feat_dim: int,
        out_channels: int,
        height: int,
        width: int,
        depth: int,
        min_res: int = 4,
        norm_eps: float = 1e-3,
    ) -> None:
        super().__init__()
        self.output_shape = (out_channels, height, width)
        self.stages = conv_stages(height, width, min_res)
        self.in_res = (height >> self.stages, width >> self.stages)
        self.in_channels = depth * 2 ** (self.stages - 1)
        self.linear = nn.Linear(feat_dim, self.in_channels * self.in_res[0] * self.in_res[1])
        layers: list[nn.Module] = []
        channels = self.in_channels
        for i in range(self.stages):
            last = i == self.stages - 1
            out = out_channels if last else channels // 2
            layers.append(nn.ConvTranspose2d(channels, out, 4, stride=2, padding=1, bias=last))
            if not last:
                layers += [ChannelLayerNorm(out, norm_eps), nn.SiLU()]
            channels = out
        self.layers = nn.Sequential(*layers)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        """:param feat: ``(..., feat_dim)``. :return: ``(..., C, H, W)`` float images."""
        batch = feat.shape[:-1]
        h, w = self.in_res
        x = self.linear(feat.reshape(-1, feat.shape[-1])).reshape(-1, h, w, self.in_channels)
        x = self.layers(x.permute(0, 3, 1, 2))  # channels_last view of (N, C, h, w)
        return x.reshape(*batch, *self.output_shape)


# ----------------------------------------------------------------------------------------------
# dict observations
# ----------------------------------------------------------------------------------------------
def _check_cameras(image_shapes: Mapping[str, tuple[int, ...]]) -> tuple[int, int, int]:
    """:return: ``(total_channels, H, W)`` after checking that all cameras share ``H x W``."""
    for key, shape in image_shapes.items():
        if len(shape) != 3:
            raise ValueError(f"Image {key!r} must have shape (C, H, W), got {tuple(shape)}")
    sizes = {tuple(shape[1:]) for shape in image_shapes.values()}
    if len(sizes) != 1:
        listing = ", ".join(f"{k}: {tuple(v)}" for k, v in image_shapes.items())
        raise ValueError(
            "All cameras must have the same height and width (they are stacked along channels "
            f"into one encoder), got {listing}"
        )
    (height, width) = sizes.pop()
    return sum(int(shape[0]) for shape in image_shapes.values()), int(height), int(width)


class MultiEncoder(nn.Module):
    """Encoder of dict observations: cameras stacked along channels -> one :class:`ConvEncoder`;
    vectors concatenated -> symlog -> :class:`MLP`; output ``concat(conv_embed, mlp_embed)``.

    :param image_shapes: ``{key: (C, H, W)}`` of the uint8 cameras (same ``H x W`` required).
    :param vector_dims: ``{key: n}`` of the 1-d vector observations.
    :param preset: sizes (``cnn_depth``, ``cnn_min_res``, ``mlp_layers``, ``mlp_units``).
    """

    def __init__(
        self, image_shapes: Mapping[str, tuple[int, ...]], vector_dims: Mapping[str, int], preset: Preset
    ) -> None:
        super().__init__()
        if not image_shapes and not vector_dims:
            raise ValueError("MultiEncoder needs at least one image or vector observation")
        overlap = set(image_shapes) & set(vector_dims)
        if overlap:
            raise ValueError(f"Keys {sorted(overlap)} are given both as images and vectors")
        self.image_shapes = {k: tuple(int(d) for d in v) for k, v in image_shapes.items()}
        self.vector_dims = {k: int(v) for k, v in vector_dims.items()}
        self.image_keys = tuple(self.image_shapes)
        self.vector_keys = tuple(self.vector_dims)
        self.cnn: ConvEncoder | None = None
        self.mlp: MLP | None = None
        out_dim = 0
        if self.image_keys:
            channels, height, width = _check_cameras(self.image_shapes)
            self.image_input_shape = (channels, height, width)
            self.cnn = ConvEncoder(
                channels, height, width, preset.cnn_depth, preset.cnn_min_res, preset.norm_eps
            )
            out_dim += self.cnn.out_dim
        if self.vector_keys:
            self.vector_size = sum(self.vector_dims.values())
            self.mlp = MLP(
                self.vector_size,
                preset.mlp_layers,
                preset.mlp_units,
                symlog_inputs=True,
                norm_eps=preset.norm_eps,
            )
            out_dim += self.mlp.out_dim
        self.out_dim = out_dim

    def image_input(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Stack the cameras along channels (in uint8) and convert once to ``[-1, 1]``.

        :param obs: dict with every image key, each ``(..., C_k, H, W)``.
        :return: ``(..., sum C_k, H, W)`` float32 (``channels_last`` for 4-d input).
        """
        images = [obs[k] for k in self.image_keys]
        stacked = images[0] if len(images) == 1 else torch.cat(images, dim=-3)
        if stacked.dtype == torch.uint8 and stacked.dim() == 4:
            out = stacked.to(dtype=torch.float32, memory_format=torch.channels_last)
            return out.mul_(2.0 / 255.0).sub_(1.0)
        return images_to_float(stacked)

    def vector_input(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """:param obs: dict with every vector key, each ``(..., n_k)``.

        :return: ``(..., sum n_k)`` float32, not symlog'd.
        """
        vectors = [obs[k].to(torch.float32) for k in self.vector_keys]
        return vectors[0] if len(vectors) == 1 else torch.cat(vectors, dim=-1)

    def forward(
        self, obs: Mapping[str, torch.Tensor], return_inputs: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """Embed one batch of observations with any leading dimensions.

        :param obs: ``{key: tensor}`` with images ``(..., C, H, W)`` (uint8) and vectors ``(..., n)``.
        :param return_inputs: also return the converted inputs (the world model reuses them as
            reconstruction targets, so images are converted only once).
        :return: ``(..., out_dim)`` embedding, or ``(embed, images (N, C, H, W) | None,
            vectors (..., V) | None)`` with ``N`` the flattened leading dimensions.
        """
        missing = [k for k in (*self.image_keys, *self.vector_keys) if k not in obs]
        if missing:
            raise KeyError(f"Observation keys {missing} are missing; got {sorted(obs)}")
        parts: list[torch.Tensor] = []
        images = vectors = None
        batch: tuple[int, ...] | None = None
        if self.cnn is not None:
            first = obs[self.image_keys[0]]
            batch = tuple(first.shape[:-3])
            images = self.image_input({k: obs[k].reshape(-1, *obs[k].shape[-3:]) for k in self.image_keys})
            parts.append(self.cnn(images).reshape(*batch, -1))
        if self.mlp is not None:
            vectors = self.vector_input(obs)
            if batch is not None and tuple(vectors.shape[:-1]) != batch:
                raise ValueError(
                    f"Vector leading dims {tuple(vectors.shape[:-1])} differ from image leading dims {batch}"
                )
            parts.append(self.mlp(vectors))
        embed = parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)
        if return_inputs:
            return embed, images, vectors
        return embed


class MultiDecoder(nn.Module):
    """Decoder mirroring :class:`MultiEncoder`: a :class:`ConvDecoder` for all camera channels
    (split back per key) and an :class:`MLP` predicting ``symlog`` of all vectors.

    :param feat_dim: model feature size (``deter + stoch * classes``).
    :param image_shapes: ``{key: (C, H, W)}`` as for the encoder.
    :param vector_dims: ``{key: n}`` as for the encoder.
    :param preset: sizes.
    """

    def __init__(
        self,
        feat_dim: int,
        image_shapes: Mapping[str, tuple[int, ...]],
        vector_dims: Mapping[str, int],
        preset: Preset,
    ) -> None:
        super().__init__()
        self.image_shapes = {k: tuple(int(d) for d in v) for k, v in image_shapes.items()}
        self.vector_dims = {k: int(v) for k, v in vector_dims.items()}
        self.image_keys = tuple(self.image_shapes)
        self.vector_keys = tuple(self.vector_dims)
        self.cnn: ConvDecoder | None = None
        self.mlp: MLP | None = None
        if self.image_keys:
            channels, height, width = _check_cameras(self.image_shapes)
            self.cnn = ConvDecoder(
                feat_dim, channels, height, width, preset.cnn_depth, preset.cnn_min_res, preset.norm_eps
            )
            self.image_splits = [self.image_shapes[k][0] for k in self.image_keys]
        if self.vector_keys:
            self.mlp = MLP(
                feat_dim,
                preset.mlp_layers,
                preset.mlp_units,
                out_dim=sum(self.vector_dims.values()),
                norm_eps=preset.norm_eps,
            )
            self.vector_splits = [self.vector_dims[k] for k in self.vector_keys]

    def decode_images(self, feat: torch.Tensor) -> torch.Tensor | None:
        """:param feat: ``(..., feat_dim)``.

        :return: ``(..., sum C_k, H, W)`` all cameras in ``[-1, 1]`` space, or ``None``.
        """
        return None if self.cnn is None else self.cnn(feat)

    def decode_vectors(self, feat: torch.Tensor) -> torch.Tensor | None:
        """:param feat: ``(..., feat_dim)``. :return: ``(..., sum n_k)`` symlog predictions, or ``None``."""
        return None if self.mlp is None else self.mlp(feat)

    def split(
        self, images: torch.Tensor | None, vectors: torch.Tensor | None, symexp_vectors: bool = True
    ) -> dict[str, torch.Tensor]:
        """Split concatenated predictions back into ``{key: tensor}``.

        :param images: output of :meth:`decode_images`.
        :param vectors: output of :meth:`decode_vectors` (symlog space).
        :param symexp_vectors: map vectors back to the raw observation space.
        """
        out: dict[str, torch.Tensor] = {}
        if images is not None:
            for key, part in zip(self.image_keys, images.split(self.image_splits, dim=-3)):
                out[key] = part
        if vectors is not None:
            if symexp_vectors:
                vectors = symexp(vectors)
            for key, part in zip(self.vector_keys, vectors.split(self.vector_splits, dim=-1)):
                out[key] = part
        return out

    def forward(self, feat: torch.Tensor) -> dict[str, torch.Tensor]:
        """Predict every observation key.

        :param feat: ``(..., feat_dim)``.
        :return: ``{image_key: (..., C_k, H, W) in [-1, 1] space, vector_key: (..., n_k) raw}``.
        """
        return self.split(self.decode_images(feat), self.decode_vectors(feat))


def trunc_normal_fan_avg_(weight: torch.Tensor, fan_in: int, fan_out: int) -> None:
    """Fill ``weight`` in place as the authors' code initialises every layer (DreamerV3's
    ``winit: normal, fan: avg``): a normal cut at two of its standard deviations, scaled so that the
    values have variance ``1 / fan_avg``, ``fan_avg = (fan_in + fan_out) / 2``.

    :param weight: any shape; its values are drawn independently
    :param fan_in: inputs of one output unit (``in_channels * kernel area`` for a convolution)
    :param fan_out: outputs fed by one input unit (``out_channels * kernel area``)
    """
    std = math.sqrt(2.0 / max(fan_in + fan_out, 1)) / _TRUNCATED_STD
    with torch.no_grad():
        nn.init.trunc_normal_(weight, 0.0, std, -2.0 * std, 2.0 * std)


def init_trunc_normal_(module: nn.Module) -> None:
    """Re-initialise every ``Linear``, ``Conv2d`` and ``ConvTranspose2d`` in ``module`` as the
    authors' code does: :func:`trunc_normal_fan_avg_` weights and zero biases.

    A layer whose weight is all zero stays zero: those are the outputs that start at 0 on purpose
    (the reward head and the critic, DreamerV3's ``outscale: 0``). LayerNorm affines keep their
    ones and zeros, as in the authors' code.
    """
    for layer in module.modules():
        if not isinstance(layer, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)) or not layer.weight.any():
            continue
        if isinstance(layer, nn.Linear):
            fan_in, fan_out = layer.in_features, layer.out_features
        else:
            area = math.prod(layer.kernel_size)
            fan_in, fan_out = layer.in_channels * area, layer.out_channels * area
        trunc_normal_fan_avg_(layer.weight, fan_in, fan_out)
        if layer.bias is not None:
            with torch.no_grad():
                layer.bias.zero_()
