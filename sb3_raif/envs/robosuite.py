"""robosuite Door and Lift with a Panda arm, four cameras and sparse reward (paper appendix G).

robosuite is not a gymnasium env, and its own ``GymWrapper`` reports the horizon as a termination and
drops the info dict, so :class:`RobosuiteTask` adapts it directly: ``ignore_done=True`` (the outer
``TimeLimit`` owns the episode length), success from ``env._check_success()``, the low-dimensional
state from robosuite's observables. Images come from our own renderer on robosuite's MuJoCo model:
robosuite's camera observables are about 4x slower and upside down.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_raif.envs.registration import ROBOSUITE_TASKS
from sb3_raif.envs.wrappers import (
    CheckedAction,
    EpisodeSuccess,
    MultiCameraObservation,
    SparseReward,
    SuccessInfo,
)

#: robosuite's own camera names; the model defines them for every manipulation task.
DEFAULT_CAMERAS = {name: name for name in ("birdview", "agentview", "sideview", "frontview")}
CONTROL_FREQ = 20


class RobosuiteTask(gym.Env):
    """A robosuite manipulation task as a gymnasium env with a flat state observation.

    :param task: robosuite environment name (``"Door"``, ``"Lift"``, ...)
    :param robots: robot name
    :param reward_shaping: robosuite's dense reward (state twins) instead of its sparse one
    :param control_freq: control frequency in Hz
    :param horizon: robosuite horizon (only sizes its internal counters; done is ignored)
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        task: str,
        robots: str = "Panda",
        reward_shaping: bool = False,
        control_freq: int = CONTROL_FREQ,
        horizon: int = 500,
    ):
        import robosuite
        from robosuite.controllers import load_composite_controller_config

        # Panda's default composite controller drives the arm with OSC_POSE (the paper's setting).
        controller = load_composite_controller_config(robot=robots)
        self._env = robosuite.make(
            task,
            robots=robots,
            controller_configs=controller,
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            use_object_obs=True,
            reward_shaping=reward_shaping,
            control_freq=control_freq,
            horizon=horizon,
            ignore_done=True,
            # Keep one MuJoCo model across resets, so the renderer and its GL context stay valid.
            hard_reset=False,
        )
        obs = self._env.reset()
        self._keys = [k for k in ("robot0_proprio-state", "object-state") if k in obs]
        n = self._flatten(obs).shape[0]
        self.observation_space = spaces.Box(-np.inf, np.inf, (n,), np.float32)
        low, high = self._env.action_spec
        self.action_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.task = task

    @property
    def model(self):
        """The raw ``mujoco.MjModel`` (for rendering)."""
        return self._env.sim.model._model

    @property
    def data(self):
        """The raw ``mujoco.MjData`` (for rendering)."""
        return self._env.sim.data._data

    @property
    def robosuite_env(self):
        """The wrapped robosuite environment."""
        return self._env

    def _flatten(self, obs: dict) -> np.ndarray:
        return np.concatenate([np.ravel(obs[k]) for k in self._keys]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            # Placement samplers and robot init noise hold references to env.rng: reseed it in place.
            self._env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        obs = self._env.reset()
        return self._flatten(obs), {}

    def step(self, action):
        obs, reward, _done, info = self._env.step(np.asarray(action, dtype=np.float64))
        return self._flatten(obs), float(reward), False, False, dict(info)

    def close(self) -> None:
        self._env.close()


def _success(env: gym.Env, _obs: np.ndarray, _info: dict) -> bool:
    base: Any = env.unwrapped
    return bool(base.robosuite_env._check_success())


def make_robosuite(
    task: str,
    image_size: int = 64,
    cameras: dict | None = None,
    state: bool = False,
    render_mode: str | None = None,
    robots: str = "Panda",
) -> gym.Env:
    """Build robosuite ``Door`` or ``Lift`` as an R-AIF environment (20 Hz; 500 agent steps when registered).

    Pixel env: Dict of the four cameras birdview, agentview, sideview, frontview; reward 1 on success,
    else 0; continues after success. State twin: the flat state and robosuite's shaped reward.

    :param task: ``"Door"`` or ``"Lift"``
    :param image_size: side of the square camera images (a multiple of 16)
    :param cameras: observation key -> robosuite camera name or :class:`FreeCamera`
    :param state: build the state twin
    :param render_mode: ``None`` or ``"rgb_array"``
    :param robots: robosuite robot name
    """
    if task not in ROBOSUITE_TASKS:
        raise ValueError(f"unknown robosuite task {task!r}; valid tasks are: {', '.join(ROBOSUITE_TASKS)}")
    env: gym.Env = RobosuiteTask(task, robots=robots, reward_shaping=state)
    env = SuccessInfo(env, _success)
    if not state:
        env = SparseReward(env, success_reward=1.0, failure_reward=0.0)
        env = MultiCameraObservation(
            env,
            cameras or DEFAULT_CAMERAS,
            image_size=image_size,
            render_mode=render_mode,
            # robosuite keeps collision meshes in geom group 0; its own renderer hides them too.
            hidden_geom_groups=(0,),
        )
    return CheckedAction(EpisodeSuccess(env))
