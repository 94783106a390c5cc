"""MKL's kernels on AMD CPUs: find out whether they are the fast ones, and the fix when not.

PyTorch's CPU wheels do their float32 matrix products (``mm``, ``addmm``, ``bmm``) and several
elementwise functions (``tanh``, ``exp``, ``erf``: ATen hands contiguous float tensors to MKL's
vector math) in Intel's MKL. MKL picks its CPU-specific kernels only when its internal check
``mkl_serv_intel_cpu_true()`` says the CPU is Intel's; on an AMD CPU it runs generic code
instead. Measured on a 2-core AMD EPYC (Zen 5, AVX-512) in docs/speed.md: a 16 x 64 update's
matrix products took twice as long, ``tanh`` and ``exp`` 6-11x as long as with MKL's own kernels;
under AVX2 caps the matrix products were no slower (MKL's generic code uses AVX2).

The function is exported by ``libtorch_cpu.so`` and called through its symbol table, so a tiny
library that defines it to return 1, loaded first with ``LD_PRELOAD``, makes MKL use the kernels
for the instructions the CPU has (the CPUs in question run them: MKL still checks AVX2, AVX-512
and so on by ``cpuid``). It changes no result beyond float rounding: only which MKL kernel runs.
``LD_PRELOAD`` is read when a process starts, so it cannot be switched on from inside Python::

    export LD_PRELOAD=$(python -m sb3_raif.mkl_preload)   # builds the library once
    python train.py

``python -m sb3_raif.mkl_preload --if-needed`` prints nothing where MKL already runs its fast
kernels (Intel CPUs, or the library already preloaded), so ``make demo`` uses it unconditionally.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

from sb3_raif.common.atomic import atomic_path

__all__ = ["build_mkl_shim", "describe_mkl", "mkl_fast_kernels", "mkl_shim_path", "warn_if_mkl_generic"]

_SYMBOL = "mkl_serv_intel_cpu_true"
_SOURCE = (
    "/* sb3_raif: let MKL pick its CPU-specific kernels on non-Intel CPUs. */\n"
    f"int {_SYMBOL}(void) {{ return 1; }}\n"
)


@functools.lru_cache(maxsize=1)
def mkl_fast_kernels() -> bool | None:
    """Whether MKL runs its CPU-specific kernels in this process.

    Asks MKL's own check: the preloaded definition where there is one, else torch's.
    ``True`` on Intel CPUs and with the library of :func:`build_mkl_shim` preloaded,
    ``False`` on other CPUs without it, ``None`` where torch has no MKL or the check is not found
    (other platforms and builds).
    """
    import torch

    if not torch.backends.mkl.is_available() or not sys.platform.startswith("linux"):
        return None
    # A preloaded definition is in the global scope; torch's own is in libtorch_cpu, which Python
    # loads privately (not into the global scope).
    libraries = [None, os.path.join(os.path.dirname(torch.__file__), "lib", "libtorch_cpu.so")]
    for library in libraries:
        try:
            check = getattr(ctypes.CDLL(library), _SYMBOL)
        except (AttributeError, OSError):
            continue
        check.restype = ctypes.c_int
        check.argtypes = []
        return bool(check())
    return None


def describe_mkl() -> str:
    """One line for benchmark headers: which of MKL's kernels this process runs."""
    fast = mkl_fast_kernels()
    if fast is None:
        return "MKL: none"
    return (
        "MKL: CPU-specific kernels" if fast else "MKL: generic kernels (see python -m sb3_raif.mkl_preload)"
    )


_warned = False


def warn_if_mkl_generic() -> bool:
    """Warn once per process when MKL runs its generic code (see the module doc for the fix).

    :return: whether MKL runs its generic code here.
    """
    global _warned
    generic = mkl_fast_kernels() is False
    if generic and not _warned:
        _warned = True
        warnings.warn(
            "MKL runs its generic kernels on this CPU (it is not Intel's): tanh and exp, and on "
            "AVX-512 CPUs the float32 matrix products, run several times slower than with MKL's "
            "own kernels. Start Python with LD_PRELOAD=$(python -m sb3_raif.mkl_preload) to "
            "use them (docs/speed.md, 'MKL on AMD CPUs').",
            UserWarning,
            stacklevel=2,
        )
    return generic


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "sb3_raif"


def mkl_shim_path() -> Path:
    """Where :func:`build_mkl_shim` puts the library (named by its source's hash)."""
    digest = hashlib.sha256(_SOURCE.encode()).hexdigest()[:12]
    return _cache_dir() / f"libmkl_intel_cpu_{digest}.so"


def build_mkl_shim(compiler: str | None = None) -> Path:
    """Build the preload library once (a C compiler is needed) and return its path.

    The compiler reads the source from stdin and writes through
    :func:`~sb3_raif.common.atomic.atomic_path`, so concurrent builds and an interrupted one never
    leave a broken file behind.

    :param compiler: the C compiler; default ``$CC``, else ``cc``, ``gcc`` or ``clang``.
    :raises RuntimeError: when no C compiler is found or the build fails.
    """
    path = mkl_shim_path()
    if path.is_file():
        return path
    candidates = [compiler] if compiler else [os.environ.get("CC"), "cc", "gcc", "clang"]
    names = [c for c in candidates if c]
    cc = next((shutil.which(c) for c in names if shutil.which(c)), None)
    if cc is None:
        raise RuntimeError(
            f"building the MKL preload library needs a C compiler (looked for {', '.join(names)})"
        )
    with atomic_path(path) as tmp:
        result = subprocess.run(
            [cc, "-x", "c", "-", "-shared", "-fPIC", "-O2", "-o", str(tmp)],
            input=_SOURCE,
            capture_output=True,
            text=True,
        )
        if result.returncode != 0:
            raise RuntimeError(f"building the MKL preload library failed ({cc}):\n{result.stderr.strip()}")
    return path
