"""Registers every ``sb3_raif/...`` environment id with gymnasium, from :mod:`sb3_raif.envs.suites`.

Entry points are strings, so registering imports neither MuJoCo nor the suites: Meta-World, robosuite
and gymnasium-robotics load only when one of their environments is made.
"""

from __future__ import annotations

import gymnasium as gym

from sb3_raif.envs.suites import NAMESPACE, SUITES, pixel_env_ids, state_env_ids

__all__ = [
    "FETCH_TASKS",
    "METAWORLD_TASKS",
    "ROBOSUITE_TASKS",
    "close_env_ids",
    "pixel_env_ids",
    "register_envs",
    "state_env_ids",
]

#: The 13 Meta-World v3 tasks of the paper (appendix G, Table 2), then button-press-wall (Figure 3).
METAWORLD_TASKS = SUITES["metaworld"].tasks
ROBOSUITE_TASKS = SUITES["robosuite"].tasks
FETCH_TASKS = SUITES["fetch"].tasks


def close_env_ids(env_id: str) -> list[str]:
    """Up to three registered env ids that look like ``env_id``, best first: the "did you mean" of
    an unknown id's error."""
    import difflib

    return difflib.get_close_matches(env_id, list(gym.registry), n=3, cutoff=0.6)


def register_envs() -> None:
    """Register all ids (idempotent). Called on ``import sb3_raif`` (gymnasium 1.x reads no plugin)."""
    for suite in SUITES.values():
        for task in suite.tasks or (None,):
            name = suite.prefix if task is None else f"{suite.prefix}{task}"
            for suffix, extra in (("", {}), ("-State", {"state": True})):
                env_id = f"{NAMESPACE}/{name}{suffix}-v0"
                if env_id in gym.registry:
                    continue
                gym.register(
                    id=env_id,
                    entry_point=suite.entry_point,
                    kwargs={**suite.task_kwargs(task), **extra},
                    max_episode_steps=suite.max_steps,
                )
