"""What a result was made with: package versions and the machine, for the files runs write."""

from __future__ import annotations

import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["compute_path", "cpu_label", "cpu_model", "machine", "versions"]

#: Distributions whose versions a result records (those installed; ``sb3_raif`` from its version file).
PACKAGES = ("torch", "stable_baselines3", "rl_zoo3", "gymnasium", "minari", "ray", "mujoco", "metaworld")


def versions() -> dict[str, str]:
    """Python's and the installed :data:`PACKAGES`' versions, and this package's."""
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name.replace("_", "-"))
        except metadata.PackageNotFoundError:
            continue
    version_file = Path(__file__).parents[1] / "version.txt"
    if version_file.exists():
        out["sb3_raif"] = version_file.read_text().strip()
    return out


def _cpuinfo() -> dict[str, str]:
    """The ``key: value`` fields of ``/proc/cpuinfo``, each as the first processor that has it gives
    it (empty where there is no such file)."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="ignore") as f:
            for line in f:
                key, sep, value = line.partition(":")
                if sep:
                    fields.setdefault(key.strip(), value.strip())
    except OSError:
        pass
    return fields


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; ``platform.processor()`` elsewhere)."""
    return _cpuinfo().get("model name") or platform.processor() or platform.machine()


def _cpu_family_model() -> str | None:
    """``"family/model"`` of the CPU from ``/proc/cpuinfo`` (``"25/1"``: AMD Zen 3), or None:
    the model name alone ("AMD EPYC" on a VM) does not tell CPU generations apart."""
    fields = _cpuinfo()
    if "cpu family" not in fields or "model" not in fields:
        return None
    return f"{fields['cpu family']}/{fields['model']}"


def cpu_label(info: dict[str, Any]) -> str:
    """A CPU as results name it, from :func:`machine`'s record (or an older run's, which has only
    some of the keys): ``"AMD EPYC (family 25 model 1, AVX2)"``, ``"... AVX512, native bf16)"``, an
    older record ``"AMD EPYC (no native bf16)"``."""
    name = str(info.get("cpu_model") or "unknown CPU")
    details = []
    if info.get("cpu_family_model"):
        family, _, model = str(info["cpu_family_model"]).partition("/")
        details.append(f"family {family} model {model}")
    if info.get("cpu_isa"):
        details.append(str(info["cpu_isa"]))
    if info.get("cpu_bf16"):
        details.append("native bf16")
    elif info.get("cpu_bf16") is False and not info.get("cpu_isa"):
        # an older record's one word on the vector unit: it tells its CPUs apart in a table
        details.append("no native bf16")
    return f"{name} ({', '.join(details)})" if details else name


def machine() -> dict[str, object]:
    """The OS, the CPU's model, family and model numbers and the vector instructions ATen runs
    (``torch.backends.cpu.get_cpu_capability()``: AVX2, AVX512, ...), whether it runs bf16
    natively (AVX512-BF16 or AMX: the update's bf16 path), whether MKL runs its CPU-specific
    kernels (:func:`~sb3_raif.common.mkl_vendor.mkl_fast_kernels`; ``None`` without MKL), the CPUs
    this process may use and the accelerator torch sees."""
    import torch

    from sb3_raif.common.mkl_vendor import mkl_fast_kernels
    from sb3_raif.common.performance import bf16_supported

    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        cpus = os.cpu_count() or 0
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {
        "platform": platform.platform(),
        "processor": platform.machine(),
        "cpu_model": cpu_model(),
        "cpu_family_model": _cpu_family_model(),
        "cpu_isa": torch.backends.cpu.get_cpu_capability(),
        "cpu_bf16": bf16_supported(torch.device("cpu")),
        "mkl_fast_kernels": mkl_fast_kernels(),
        "cpus": cpus,
        "gpu": gpu,
    }


def compute_path(model: object) -> str:
    """``"bf16"`` where a model's conv encoder and decoder run in bfloat16 (``precision``), else
    ``"float32"``: which of the two paths produced a result (they learn differently in detail)."""
    import torch

    from sb3_raif.common.performance import resolve_precision

    policy: Any = getattr(model, "policy", None)
    world_model = getattr(policy, "world_model", None)
    if policy is None or world_model is None or not hasattr(policy, "precision"):
        return "float32"  # SB3's own algorithms
    depth = policy.preset.cnn_depth if world_model.image_keys else None
    dtype = resolve_precision(policy.precision, policy.device, depth)
    return "bf16" if dtype == torch.bfloat16 else "float32"
