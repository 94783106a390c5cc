"""Each convolution of the conv encoder and image decoder alone, against a GEMM of the same size.

Usage::

    python benchmarks/conv_layers.py                  # the tiny preset's layers on 1,024 frames
    python benchmarks/conv_layers.py --preset small --frames 512

For every ``Conv2d`` of :class:`~sb3_raif.common.networks.ConvEncoder` and every
``ConvTranspose2d`` of :class:`~sb3_raif.common.networks.ConvDecoder` (64x64 RGB, the preset's
``cnn_depth``), float32, channels-last maps as the networks use them: the forward alone and the
forward with the backward of the input and the weight, and the forward's product as one
``(rows, k) @ (k, n)`` matrix product, each the median over ``--min-time`` seconds of calls
(``torch.utils.benchmark``), in ms and GFLOP/s. The first line is MKL's float32 GEMM on
2,048-square matrices with 1 and with all threads: what the CPU's matrix products reach. It says
whether a convolution runs below the GEMM of its size (a faster kernel could help) or as fast
(only less arithmetic would).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.benchmark import Timer


def _median_ms(fn: Callable[[], object], min_time: float, threads: int | None = None) -> float:
    """Median milliseconds per call over blocks of calls lasting ``min_time`` seconds in all, on
    ``threads`` threads (torch's setting by default; ``Timer`` alone would use one)."""
    timer = Timer("fn()", globals={"fn": fn}, num_threads=threads or torch.get_num_threads())
    return 1000.0 * timer.blocked_autorange(min_run_time=min_time).median


def gemm_gflops(size: int = 2048, min_time: float = 1.0) -> dict[int, float]:
    """GFLOP/s of a ``size``-square float32 matrix product with 1 thread and with all of them."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    return {
        n: 2 * size**3 / (_median_ms(lambda: a @ b, min_time, n) / 1000.0) / 1e9
        for n in sorted({1, torch.get_num_threads()})
    }


def layer_rows(
    preset: str = "tiny", frames: int = 1024, min_time: float = 1.0
) -> list[dict[str, float | str]]:
    """One row per convolution of the encoder and decoder of ``preset`` (see the module doc)."""
    from sb3_raif.common.networks import ConvDecoder, ConvEncoder
    from sb3_raif.common.presets import get_preset

    p = get_preset(preset)
    encoder = ConvEncoder(3, 64, 64, p.cnn_depth, p.cnn_min_res)
    decoder = ConvDecoder(p.feat_size, 3, 64, 64, p.cnn_depth, p.cnn_min_res)
    rows: list[dict[str, float | str]] = []
    size = 64
    for conv in (m for m in encoder.layers if isinstance(m, nn.Conv2d)):
        rows.append(_measure(conv, frames, size, min_time, transposed=False))
        size //= conv.stride[0]
    size = decoder.in_res[0]
    for conv in (m for m in decoder.layers if isinstance(m, nn.ConvTranspose2d)):
        rows.append(_measure(conv, frames, size, min_time, transposed=True))
        size *= conv.stride[0]
    return rows


def _measure(conv: nn.Conv2d | nn.ConvTranspose2d, frames: int, size: int, min_time: float, transposed: bool):
    c_in, c_out = conv.in_channels, conv.out_channels
    kh, kw = conv.kernel_size
    x = torch.randn(frames, c_in, size, size).contiguous(memory_format=torch.channels_last).requires_grad_()
    weight = conv.weight.detach().clone().requires_grad_()
    stride, padding = conv.stride, conv.padding
    if transposed:
        out_size = (size - 1) * stride[0] - 2 * padding[0] + kh  # type: ignore[index]
        # each input pixel times the whole (c_in, c_out * kh * kw) kernel
        m, k, n = frames * size * size, c_in, c_out * kh * kw

        def forward() -> torch.Tensor:
            return F.conv_transpose2d(x, weight, stride=stride, padding=padding)  # type: ignore[arg-type]
    else:
        out_size = (size + 2 * padding[0] - kh) // stride[0] + 1  # type: ignore[index, operator]
        # each output pixel's window (kh * kw * c_in) times the kernel
        m, k, n = frames * out_size * out_size, c_in * kh * kw, c_out

        def forward() -> torch.Tensor:
            return F.conv2d(x, weight, stride=stride, padding=padding)  # type: ignore[arg-type]

    grad = torch.randn_like(forward())
    flop = 2.0 * m * k * n
    fwd = _median_ms(forward, min_time)
    both = _median_ms(lambda: torch.autograd.grad(forward(), (x, weight), grad), min_time)
    a, b = torch.randn(m, k), torch.randn(k, n)
    gemm = _median_ms(lambda: a @ b, min_time)
    kind = "decoder" if transposed else "encoder"
    return {
        "layer": f"{kind} {c_in} -> {c_out}, {size}x{size} -> {out_size}x{out_size}",
        "gflop": flop / 1e9,
        "forward_ms": fwd,
        "forward_gflops": flop / fwd / 1e6,
        "backward_ms": both,
        "backward_gflops": 3 * flop / both / 1e6,
        "gemm_ms": gemm,
        "gemm_gflops": flop / gemm / 1e6,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--frames", type=int, default=1024, help="frames per call (tiny's 16 x 64 = 1,024)")
    parser.add_argument("--min-time", type=float, default=1.0, help="seconds of calls per measurement")
    args = parser.parse_args(argv)
    peak = gemm_gflops(min_time=args.min_time)
    isa = torch.backends.cpu.get_cpu_capability()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {isa}")
    print("GEMM 2048^2 float32: " + ", ".join(f"{v:.0f} GFLOP/s on {n} thread(s)" for n, v in peak.items()))
    header = ("fwd ms", "GF/s", "fwd+bwd ms", "GF/s", "GEMM ms", "GF/s")
    print("{:44s} {:>8s} {:>6s} {:>11s} {:>6s} {:>8s} {:>6s}".format("layer", *header))
    for r in layer_rows(args.preset, args.frames, args.min_time):
        print(
            f"{r['layer']:44s} {r['forward_ms']:8.1f} {r['forward_gflops']:6.0f} {r['backward_ms']:11.1f} "
            f"{r['backward_gflops']:6.0f} {r['gemm_ms']:8.1f} {r['gemm_gflops']:6.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
