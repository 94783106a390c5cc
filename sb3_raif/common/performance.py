"""Speed settings of the update: bf16 autocast, CPU settings, multi-threaded random numbers.

What each one buys was measured with ``benchmarks/speed.py`` (tiny preset, 16 x 64 batch, 2-core
AVX-512/AMX CPU); ``docs/speed.md`` has the numbers. Only settings that paid are used:

* :func:`tune_cpu_allocator`: glibc's ``malloc`` serves every block above 32 MB with a fresh
  ``mmap`` and unmaps it on ``free``, so each large activation of the update (a 1,024-frame
  batch of conv feature maps is 67 MB) is page-faulted and zeroed anew on every update; a 67 MB
  ``clone`` took 4x as long as a copy into an existing tensor. Keeping freed memory in the heap
  made the whole update 1.6x faster with the reference IG path and about 10 % faster with the
  fused kernels. It is process-wide and cannot be undone (the process keeps its peak heap), so it
  is applied once, on CPU only, and can be switched off; :func:`flush_denormals` scopes the other
  CPU setting, flushing denormals, to the update.
* :func:`resolve_precision`: bfloat16 autocast for the convolutional encoder and decoder only
  (oneDNN runs them on AMX tiles); the recurrent scans, heads and losses stay float32, where
  autocast measured slower (many small ops, each with a cast) and where the distributions need
  float32 anyway.
* :func:`randn`: the information gain needs ``members x H*B*T x stoch*classes`` standard
  normals per update (33.5 M at the tiny preset); PyTorch's CPU generator draws them on one
  thread (150-230 ms), this draws them on all intra-op threads at once (2.2x faster on 2 cores).
  Drawing them on a background thread during the world-model step instead was tried and measured
  slower (4 %): the extra thread stalls the OpenMP threads of the convolutions.
* :func:`isolate_inductor_cache`: not a speed setting but a guard for ``compile_networks`` under
  ``ATEN_CPU_CAPABILITY`` (the cap that imitates an older CPU), whose graphs Inductor's on-disk
  cache would otherwise hand to later runs without the cap.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import getpass
import logging
import math
import os
import re
import sys
import tempfile
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import torch

__all__ = [
    "MIN_BF16_CONV_DEPTH",
    "PRECISIONS",
    "autocast",
    "bf16_supported",
    "flush_denormals",
    "isolate_inductor_cache",
    "randn",
    "resolve_precision",
    "tune_cpu",
    "tune_cpu_allocator",
]

logger = logging.getLogger("sb3_raif.performance")

#: Values accepted by ``precision``.
PRECISIONS = ("auto", "float32", "bfloat16")

# glibc mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_allocator_tuned = False
_allocator_lock = threading.Lock()


def tune_cpu_allocator() -> bool:
    """Make glibc ``malloc`` keep freed memory for reuse instead of returning it to the OS.

    Sets ``M_MMAP_MAX = 0`` (large blocks come from the heap, not from a fresh ``mmap`` each
    time) and the largest trim threshold (2 GB: freed heap memory is not given back), as starting
    Python with ``MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=2147483647`` would. The process then keeps
    its peak memory until it exits (PyTorch's CUDA allocator behaves the same way on GPU).
    Idempotent; does nothing off Linux/glibc.

    :return: whether the allocator is tuned (now or by an earlier call).
    """
    global _allocator_tuned
    with _allocator_lock:
        if _allocator_tuned:
            return True
        if not sys.platform.startswith("linux"):
            return False
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            mallopt = libc.mallopt
        except (OSError, AttributeError):  # musl and other libcs have no mallopt
            return False
        mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        mallopt.restype = ctypes.c_int
        # mallopt takes an int; 2**31 - 1 bytes is the largest trim threshold it can hold, far
        # above any single free the update does, so the heap is effectively never trimmed.
        ok = mallopt(_M_MMAP_MAX, 0) == 1 and mallopt(_M_TRIM_THRESHOLD, 2**31 - 1) == 1
        _allocator_tuned = bool(ok)
        if ok:
            logger.info("glibc malloc tuned for the update (no mmap for large blocks, no trimming)")
        return _allocator_tuned


def tune_cpu() -> bool:
    """The process-wide CPU setting of ``RAIF(tune_cpu=True)``: :func:`tune_cpu_allocator`.

    The other half of ``tune_cpu``, flushing denormals, is not process-wide: the policy's update
    steps run inside :func:`flush_denormals` only.

    :return: whether the allocator is tuned.
    """
    return tune_cpu_allocator()


@contextlib.contextmanager
def flush_denormals(enabled: bool = True) -> Iterator[None]:
    """Flush denormal floats to zero (``torch.set_flush_denormal``) inside the block only.

    Denormals (magnitudes below 1.2e-38) take the CPU's slow microcoded path, which small
    gradients of the imagination backward hit: the full tiny update took 1,688 instead of
    1,789 ms (median of 8 alternating updates). GPUs flush them by default; the effect on training
    is far below float32 rounding elsewhere. The setting is CPU state shared with numpy and every
    other library on the thread (hypothesis, for one, refuses to run under it), so it is switched
    off again on exit; PyTorch offers no way to read it, so "off" (the default) is what is restored.

    :param enabled: ``False`` makes the block a no-op.
    """
    if not enabled:
        yield
        return
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


def isolate_inductor_cache() -> str | None:
    """Give ``torch.compile`` a cache folder of its own while ``ATEN_CPU_CAPABILITY`` caps the CPU.

    Inductor's FX graph cache does not key its entries on that variable (torch 2.13): a graph
    generated under ``ATEN_CPU_CAPABILITY=avx2`` (8-wide vector code) is served to a later run
    without the cap on an AVX-512 CPU, which compiles the same source with AVX-512 flags (16-wide
    vectors). Measured on an AVX-512 EPYC: a small compiled function then returned wrong values,
    and the compiled R-AIF update overwrote its stack and died with a bus error
    (``docs/speed.md``, "The ISA caps on an AVX-512 CPU"). So while the variable is set and
    ``TORCHINDUCTOR_CACHE_DIR`` is not, the cache moves to Inductor's default folder with the
    capability's name appended, and runs with and without the cap never share graphs. It must run
    before the process's first compile; the policy calls it when ``compile_networks`` is set.

    :return: the folder it chose, or ``None`` where it changed nothing (no cap set, or a cache
        folder already given)
    """
    capability = os.environ.get("ATEN_CPU_CAPABILITY", "").strip().lower()
    if not capability or os.environ.get("TORCHINDUCTOR_CACHE_DIR"):
        return None
    folder = f"{_default_inductor_cache_dir()}_{re.sub(r'[^a-z0-9]+', '_', capability)}"
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = folder
    logger.info("ATEN_CPU_CAPABILITY=%s: torch.compile caches its graphs in %s", capability, folder)
    return folder


def _default_inductor_cache_dir() -> str:
    """Inductor's own default cache folder (its helper where this torch has it)."""
    try:
        from torch._inductor.runtime.cache_dir_utils import default_cache_dir
    except ImportError:  # pragma: no cover - older or newer torch without the helper
        return os.path.join(tempfile.gettempdir(), f"torchinductor_{getpass.getuser()}")
    return default_cache_dir()


def bf16_supported(device: torch.device) -> bool:
    """Whether ``device`` runs bfloat16 matmuls and convolutions natively.

    CPU: AVX512-BF16 or AMX (oneDNN's bf16 kernels; without them bf16 is emulated and slower
    than float32). CUDA: compute capability 8.0 (Ampere) or newer.
    """
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported(including_emulation=False)
    if device.type == "cpu":
        return _cpu_has_bf16()
    return False


@functools.lru_cache(maxsize=1)
def _cpu_has_bf16() -> bool:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="ignore") as f:
            flags = next((line for line in f if line.startswith("flags")), "")
    except OSError:
        return False
    return any(flag in flags.split() for flag in ("avx512_bf16", "amx_bf16"))


#: ``precision="auto"`` uses bf16 from this first-stage conv depth on: at the tiny preset's 16
#: channels the update was 1.2x faster in bf16, at the debug preset's 4 it was 1.25x slower
#: (casts cost more than the small convs gain; AMX tiles are 16 rows wide).
MIN_BF16_CONV_DEPTH = 16


def resolve_precision(
    precision: str, device: torch.device, conv_depth: int | None = None
) -> torch.dtype | None:
    """The autocast dtype of the conv encoder/decoder for a ``precision`` setting.

    :param precision: ``"auto"`` (bfloat16 where :func:`bf16_supported` and the convs are at least
        :data:`MIN_BF16_CONV_DEPTH` channels deep, else float32), ``"float32"`` or ``"bfloat16"``.
    :param device: the training device.
    :param conv_depth: channels of the first conv stage (``Preset.cnn_depth``); ``None`` for a model
        without images (``"auto"`` then means float32).
    :return: ``torch.bfloat16``, or ``None`` for plain float32.
    :raises ValueError: for another value.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}; got {precision!r}")
    if precision == "float32":
        return None
    if precision == "bfloat16":
        return torch.bfloat16
    if conv_depth is None or conv_depth < MIN_BF16_CONV_DEPTH:
        return None
    return torch.bfloat16 if bf16_supported(device) else None


@contextlib.contextmanager
def autocast(device: torch.device, dtype: torch.dtype | None) -> Iterator[None]:
    """``torch.autocast`` on ``device`` with ``dtype``; a no-op for ``dtype=None``."""
    if dtype is None:
        yield
        return
    with torch.autocast(device.type, dtype=dtype):
        yield


#: Below this many numbers :func:`randn` draws on the calling thread (the hand-off costs more).
MIN_PARALLEL_NORMALS = 2**20

_executor: ThreadPoolExecutor | None = None
_executor_lock = threading.Lock()


def _workers() -> ThreadPoolExecutor:
    global _executor
    with _executor_lock:
        if _executor is None:
            _executor = ThreadPoolExecutor(
                max_workers=max(torch.get_num_threads(), 1), thread_name_prefix="sb3_raif_rng"
            )
        return _executor


def randn(
    shape: tuple[int, ...], dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu"
) -> torch.Tensor:
    """Standard normal noise; on CPU drawn by ``torch.get_num_threads()`` threads at once.

    PyTorch's CPU generator fills a tensor on one thread (33.5 M normals of a tiny-preset IG took
    150-230 ms). Here each thread fills a contiguous part with its own ``torch.Generator``,
    seeded from the default generator, so the result is reproducible under ``torch.manual_seed``
    (for a given thread count) but differs from ``torch.randn``'s numbers. Measured on 2 cores:
    2.2x faster. Small draws, other devices and a single thread use ``torch.randn``.
    """
    device = torch.device(device)
    threads = torch.get_num_threads()
    numel = math.prod(shape)
    if device.type != "cpu" or threads < 2 or numel < MIN_PARALLEL_NORMALS:
        return torch.randn(shape, dtype=dtype, device=device)
    out = torch.empty(shape, dtype=dtype)
    parts = out.view(-1).chunk(threads)
    seeds = torch.randint(0, 2**62, (len(parts),)).tolist()

    def fill(i: int) -> None:
        generator = torch.Generator()
        generator.manual_seed(seeds[i])
        parts[i].normal_(generator=generator)

    futures = [_workers().submit(fill, i) for i in range(1, len(parts))]
    fill(0)
    for future in futures:
        future.result()
    return out
