"""gymnasium-robotics Fetch Reach and Push through the same wrappers (beyond the paper).

Goal-varying sparse tasks with their native reward (-1 per step, 0 when the goal is reached) and
``info["is_success"]``; a Dict of three free cameras. The goal marker is a model site that Fetch only
moves inside its own ``render()``, so the wrapper calls that hook before rendering.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_raif.envs.registration import FETCH_TASKS
from sb3_raif.envs.rendering import FreeCamera
from sb3_raif.envs.wrappers import CheckedAction, EpisodeSuccess, MultiCameraObservation, SuccessInfo

_LOOKAT = (1.3, 0.75, 0.5)
DEFAULT_CAMERAS = {
    "front": FreeCamera(distance=1.5, azimuth=180.0, elevation=-25.0, lookat=_LOOKAT),
    "top": FreeCamera(distance=1.4, azimuth=180.0, elevation=-85.0, lookat=_LOOKAT),
    "side": FreeCamera(distance=1.5, azimuth=90.0, elevation=-20.0, lookat=_LOOKAT),
}


class FetchTask(gym.Env):
    """A Fetch env with its goal dict flattened into one float32 vector (observation, achieved, desired).

    The Fetch env is held, not wrapped: its ``compute_reward`` would otherwise make SB3 take the
    pixel env for a goal-conditioned (HER) env.
    """

    metadata = {"render_modes": []}
    KEYS = ("observation", "achieved_goal", "desired_goal")

    def __init__(self, task: str, reward_type: str):
        from gymnasium_robotics.envs.fetch.push import MujocoFetchPushEnv
        from gymnasium_robotics.envs.fetch.reach import MujocoFetchReachEnv

        cls = {"Reach": MujocoFetchReachEnv, "Push": MujocoFetchPushEnv}[task]
        self.fetch_env = cls(reward_type=reward_type)
        n = sum(self.fetch_env.observation_space[k].shape[0] for k in self.KEYS)
        self.observation_space = spaces.Box(-np.inf, np.inf, (n,), np.float32)
        self.action_space = self.fetch_env.action_space
        self.task = task

    @property
    def model(self):
        """The ``mujoco.MjModel`` (for rendering)."""
        return self.fetch_env.model

    @property
    def data(self):
        """The ``mujoco.MjData`` (for rendering)."""
        return self.fetch_env.data

    def _flatten(self, obs: dict) -> np.ndarray:
        return np.concatenate([obs[k] for k in self.KEYS]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.fetch_env.reset(seed=seed, options=options)
        return self._flatten(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.fetch_env.step(action)
        return self._flatten(obs), float(reward), bool(terminated), bool(truncated), info

    def close(self) -> None:
        self.fetch_env.close()


def _success(_env: gym.Env, _obs: np.ndarray, info: dict) -> bool:
    return bool(info.get("is_success", 0.0) > 0.5)


def _show_goal(env: gym.Env) -> None:
    # Fetch moves its goal marker (a model site) only inside its own render(); do that before drawing.
    base: Any = env.unwrapped
    base.fetch_env._render_callback()


def make_fetch(
    task: str,
    image_size: int = 64,
    cameras: dict | None = None,
    state: bool = False,
    render_mode: str | None = None,
) -> gym.Env:
    """Build Fetch ``Reach`` or ``Push`` (50 agent steps when registered).

    :param task: ``"Reach"`` or ``"Push"``
    :param image_size: side of the square camera images (a multiple of 16)
    :param cameras: observation key -> :class:`FreeCamera` or model camera name
    :param state: build the state twin (flat observation, gymnasium-robotics' dense reward)
    :param render_mode: ``None`` or ``"rgb_array"``
    """
    if task not in FETCH_TASKS:
        raise ValueError(f"unknown Fetch task {task!r}; valid tasks are: {', '.join(FETCH_TASKS)}")
    env: gym.Env = FetchTask(task, reward_type="dense" if state else "sparse")
    env = SuccessInfo(env, _success)
    if not state:
        env = MultiCameraObservation(
            env,
            cameras or DEFAULT_CAMERAS,
            image_size=image_size,
            before_render=_show_goal,
            render_mode=render_mode,
        )
    return CheckedAction(EpisodeSuccess(env))
