"""Pixel and multi-camera sparse-reward environments of the R-AIF paper (appendix G), plus Fetch.

Importing this package registers every environment id with gymnasium (``sb3_raif/...``) and sets
``MUJOCO_GL=egl`` when it is unset, so MuJoCo renders headless. The suites themselves are imported
lazily by their entry points: registering costs nothing, and Meta-World or robosuite are only needed
for the environments that use them.
"""

import os

# MuJoCo reads MUJOCO_GL once, when it is first imported; unset, it falls back to GLFW and fails on a
# machine without a display. Set it before anything below can import mujoco.
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from sb3_raif.envs.registration import (
    FETCH_TASKS,
    METAWORLD_TASKS,
    ROBOSUITE_TASKS,
    close_env_ids,
    pixel_env_ids,
    register_envs,
    state_env_ids,
)

register_envs()


def make_metaworld(task: str, **kwargs):
    """Build a Meta-World v3 task with R-AIF's cameras and sparse reward.

    See :func:`sb3_raif.envs.metaworld.make_metaworld` for the arguments.
    """
    from sb3_raif.envs.metaworld import make_metaworld as _make

    return _make(task, **kwargs)


__all__ = [
    "FETCH_TASKS",
    "METAWORLD_TASKS",
    "ROBOSUITE_TASKS",
    "close_env_ids",
    "make_metaworld",
    "pixel_env_ids",
    "register_envs",
    "state_env_ids",
]
