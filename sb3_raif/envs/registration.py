"""Registers every ``sb3_raif/...`` environment id with gymnasium.

Entry points are strings, so registering imports neither MuJoCo nor the suites: Meta-World, robosuite
and gymnasium-robotics load only when one of their environments is made.
"""

from __future__ import annotations

import gymnasium as gym

#: The 13 Meta-World v3 tasks of the paper (appendix G, Table 2).
METAWORLD_TASKS = (
    "button-press",
    "drawer-close",
    "window-open",
    "handle-pull",
    "door-close",
    "door-open",
    "reach",
    "pick-place",
    "push",
    "soccer",
    "plate-slide",
    "disassemble",
    "lever-pull",
)
ROBOSUITE_TASKS = ("Door", "Lift")
FETCH_TASKS = ("Reach", "Push")

NAMESPACE = "sb3_raif"
MOUNTAIN_CAR_STEPS = 100
METAWORLD_STEPS = 160
ROBOSUITE_STEPS = 500
FETCH_STEPS = 50


def _ids() -> list[tuple[str, str, dict, int]]:
    """(name, entry point, kwargs, max agent steps) of every pixel env; each has a ``-State`` twin."""
    out = [("PixelMountainCar", "sb3_raif.envs.mountain_car:make_mountain_car", {}, MOUNTAIN_CAR_STEPS)]
    out += [
        (f"MetaWorld-{task}", "sb3_raif.envs.metaworld:make_metaworld", {"task": task}, METAWORLD_STEPS)
        for task in METAWORLD_TASKS
    ]
    out += [
        (f"Robosuite-{task}", "sb3_raif.envs.robosuite:make_robosuite", {"task": task}, ROBOSUITE_STEPS)
        for task in ROBOSUITE_TASKS
    ]
    out += [
        (f"Fetch-{task}", "sb3_raif.envs.fetch:make_fetch", {"task": task}, FETCH_STEPS)
        for task in FETCH_TASKS
    ]
    return out


def pixel_env_ids() -> list[str]:
    """Every registered pixel (image or multi-camera) environment id."""
    return [f"{NAMESPACE}/{name}-v0" for name, *_ in _ids()]


def state_env_ids() -> list[str]:
    """Every registered state twin id (``.../<Name>-State-v0``)."""
    return [f"{NAMESPACE}/{name}-State-v0" for name, *_ in _ids()]


def register_envs() -> None:
    """Register all ids (idempotent). Called on ``import sb3_raif`` and by gymnasium's plugin hook."""
    for name, entry_point, kwargs, steps in _ids():
        for suffix, extra in (("", {}), ("-State", {"state": True})):
            env_id = f"{NAMESPACE}/{name}{suffix}-v0"
            if env_id in gym.registry:
                continue
            gym.register(
                id=env_id,
                entry_point=entry_point,
                kwargs={**kwargs, **extra},
                max_episode_steps=steps,
            )
