"""Meta-World v3 tasks with R-AIF's three free cameras and sparse reward (paper appendix G).

Each task is built from Meta-World's goal-observable class, with goals drawn afresh at every reset
from the env's own seeded generator (Meta-World's MT1 instead cycles 50 pre-generated goals and
ignores ``reset(seed=...)``). The pixel env: Dict of three 64x64 cameras, action repeat 3, 160 agent
steps, reward ``success - 1`` per env step (-480 for a never-solved episode), the episode continues
after success. The state twin: the 39-dim state and Meta-World's shaped reward.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from sb3_raif.envs.rendering import CameraSpec, FreeCamera
from sb3_raif.envs.suites import SUITES
from sb3_raif.envs.wrappers import (
    ActionRepeat,
    CheckedAction,
    EpisodeSuccess,
    MultiCameraObservation,
    SparseReward,
    SuccessInfo,
    check_image_size,
)

#: The paper's viewpoints: a front view, a top-down view and a view of the workspace.
DEFAULT_CAMERAS: dict[str, CameraSpec] = {
    "cam0": FreeCamera(distance=1.2, azimuth=180.0, elevation=0.0, lookat=(0.0, 0.6, 0.35)),
    "cam1": FreeCamera(distance=1.2, azimuth=270.0, elevation=-85.0, lookat=(0.0, 0.4, 0.35)),
    "cam2": FreeCamera(distance=0.8, azimuth=35.0, elevation=-25.0, lookat=(-0.2, 0.6, 0.25)),
}
ACTION_REPEAT = 3


def metaworld_task_names() -> list[str]:
    """Every Meta-World v3 task name (without the ``-v3`` suffix)."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return sorted(name[: -len("-v3")] for name in ALL_V3_ENVIRONMENTS)


def _canonical_task(task: str) -> str:
    names = metaworld_task_names()
    name = task[: -len("-v3")] if task.endswith("-v3") else task
    if name not in names:
        raise ValueError(f"unknown Meta-World task {task!r}; valid v3 tasks are: {', '.join(names)}")
    return name


class MetaWorldTask(gym.Env):
    """A goal-observable Meta-World v3 env as a plain gymnasium env with seeded, randomised goals.

    ``reset(seed=s)`` reseeds the env's generator, so the goal and the episode are reproducible.
    The observation is cast to float32 and its space declared unbounded (Meta-World's declared bounds
    do not hold for every task's goal). The Meta-World env is held, not wrapped: its
    ``compute_reward`` would otherwise make SB3 take it for a goal-conditioned env.
    """

    metadata = {"render_modes": []}

    def __init__(self, task: str, max_env_steps: int):
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

        env = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{task}-v3-goal-observable"]()
        # New goal at every reset, drawn from env.np_random (which reset(seed=) reseeds).
        env._freeze_rand_vec = False
        env.seeded_rand_vec = True
        # Meta-World raises past max_path_length; our time limit is set in agent steps outside.
        env.max_path_length = max_env_steps
        self.metaworld_env = env
        self.task = task
        shape = env.observation_space.shape
        assert shape is not None
        n = shape[0]
        self.observation_space = spaces.Box(-np.inf, np.inf, (n,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, env.action_space.shape, np.float32)

    @property
    def model(self):
        """The ``mujoco.MjModel`` (for rendering)."""
        return self.metaworld_env.model

    @property
    def data(self):
        """The ``mujoco.MjData`` (for rendering)."""
        return self.metaworld_env.data

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.metaworld_env.seed(seed)
        obs, info = self.metaworld_env.reset()
        # Meta-World moves its goal site after its last forward pass, leaving site_xpos (what the
        # renderer draws) from the previous goal: recompute so the first frame shows this episode's.
        mujoco.mj_forward(self.metaworld_env.model, self.metaworld_env.data)
        return obs.astype(np.float32), info

    def step(self, action):
        obs, reward, terminated, _truncated, info = self.metaworld_env.step(action)
        # Meta-World flags truncation at max_path_length; the outer TimeLimit owns the episode length.
        return obs.astype(np.float32), float(reward), bool(terminated), False, info

    def close(self) -> None:
        self.metaworld_env.close()


def _success(_env: gym.Env, _obs: np.ndarray, info: dict) -> bool:
    return bool(info.get("success", 0.0) > 0.5)


def make_metaworld(
    task: str,
    image_size: int = 64,
    cameras: Mapping[str, CameraSpec] | None = None,
    action_repeat: int = ACTION_REPEAT,
    max_episode_steps: int = SUITES["metaworld"].max_steps,
    state: bool = False,
    render_mode: str | None = None,
) -> gym.Env:
    """Build a Meta-World v3 task as an R-AIF environment.

    Use it directly for any v3 task or custom cameras; registered ids add a
    ``TimeLimit(max_episode_steps)`` on top::

        env = gym.wrappers.TimeLimit(make_metaworld("shelf-place", cameras={"top": FreeCamera(...)}), 160)

    :param task: a Meta-World v3 task name, with or without ``-v3`` (e.g. ``"button-press"``)
    :param image_size: side of the square camera images (a multiple of 16)
    :param cameras: observation key -> :class:`FreeCamera` or model camera name; default the paper's three
    :param action_repeat: simulator steps per agent step
    :param max_episode_steps: agent steps per episode (sizes Meta-World's own path-length guard)
    :param state: build the state twin (Box observation, shaped reward, no rendering)
    :param render_mode: ``None`` or ``"rgb_array"`` (the cameras side by side)
    """
    name = _canonical_task(task)
    check_image_size(image_size)
    env: gym.Env = MetaWorldTask(name, max_env_steps=max_episode_steps * action_repeat)
    env = SuccessInfo(env, _success)
    if not state:
        env = SparseReward(env, success_reward=0.0, failure_reward=-1.0)
    env = ActionRepeat(env, action_repeat)
    if not state:
        env = MultiCameraObservation(
            env, cameras or DEFAULT_CAMERAS, image_size=image_size, render_mode=render_mode
        )
    return CheckedAction(EpisodeSuccess(env))


def scripted_policy(task: str):
    """Meta-World's own scripted expert for ``task``: an object with ``get_action(state) -> action``."""
    from metaworld.policies import ENV_POLICY_MAP

    name = _canonical_task(task)
    policy_class: Any = ENV_POLICY_MAP[f"{name}-v3"]  # concrete policies (the map's type is the base)
    return policy_class()
