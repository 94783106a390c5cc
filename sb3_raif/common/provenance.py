"""What a result was made with: package versions and the machine, for the files runs write."""

from __future__ import annotations

import os
import platform
from importlib import metadata
from pathlib import Path

__all__ = ["machine", "versions"]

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


def machine() -> dict[str, object]:
    """The OS, the CPUs this process may use and the accelerator torch sees."""
    import torch

    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        cpus = os.cpu_count() or 0
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {"platform": platform.platform(), "processor": platform.machine(), "cpus": cpus, "gpu": gpu}
