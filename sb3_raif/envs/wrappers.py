"""Reusable wrappers that turn a (MuJoCo) gymnasium environment into an R-AIF task.

They compose from the inside out, each doing one thing::

    env = SuccessInfo(base, success_fn)        # info["is_success"], info["state"]
    env = SparseReward(env, 0.0, -1.0)         # reward from the success predicate, per env step
    env = ActionRepeat(env, 3)                 # sums rewards, stops at termination
    env = MultiCameraObservation(env, cams)    # Dict of uint8 camera images, rendered once per agent step
    env = EpisodeSuccess(env)                  # info["episode_success"]: any success step so far
    env = CheckedAction(env)                   # clear errors for NaN or wrongly shaped actions

Rendering sits outside the action repeat so that a 3x repeat renders once, not three times.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_raif.envs.rendering import CameraSpec, MultiCameraRenderer, check_cameras


def check_image_size(image_size: int) -> int:
    """Validate an image side length: the conv encoder halves it four times, so it must divide by 16."""
    if isinstance(image_size, bool) or not isinstance(image_size, (int, np.integer)):
        raise TypeError(f"image_size must be an int (a multiple of 16), got {image_size!r}")
    if image_size < 16 or image_size % 16:
        raise ValueError(
            f"image_size must be a positive multiple of 16 (the encoder halves it four times "
            f"down to 4x4 at 64), got {image_size}"
        )
    return int(image_size)


def _flat_state(obs: Any) -> np.ndarray:
    if isinstance(obs, Mapping):
        return np.concatenate([np.ravel(obs[k]) for k in sorted(obs)]).astype(np.float32)
    return np.asarray(obs, dtype=np.float32).ravel()


class SuccessInfo(gym.Wrapper):
    """Adds ``info["is_success"]`` (from a predicate) and ``info["state"]`` to every reset and step.

    :param env: the environment
    :param success_fn: ``(env, obs, info) -> bool``; ``env`` is this wrapper's inner env
    :param state_fn: ``(env, obs) -> np.ndarray`` low-dimensional state; default: the flattened observation
    :param terminate_on_success: end the episode (``terminated=True``) on the first success step
    """

    def __init__(
        self,
        env: gym.Env,
        success_fn: Callable[[gym.Env, Any, dict], bool],
        state_fn: Callable[[gym.Env, Any], np.ndarray] | None = None,
        terminate_on_success: bool = False,
    ):
        super().__init__(env)
        self._success_fn = success_fn
        self._state_fn = state_fn or (lambda _env, obs: _flat_state(obs))
        self.terminate_on_success = terminate_on_success

    def _annotate(self, obs: Any, info: dict) -> bool:
        success = bool(self._success_fn(self.env, obs, info))
        info["is_success"] = success
        info["state"] = np.asarray(self._state_fn(self.env, obs), dtype=np.float32)
        return success

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._annotate(obs, info)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        success = self._annotate(obs, info)
        terminated = bool(terminated) or (self.terminate_on_success and success)
        return obs, reward, terminated, truncated, info


class SparseReward(gym.Wrapper):
    """Replaces the reward by ``success_reward`` on success steps and ``failure_reward`` elsewhere.

    Needs ``info["is_success"]`` from the inner env (for example :class:`SuccessInfo`).
    The paper's rewards: mountain car and Meta-World ``(0, -1)``, robosuite ``(1, 0)``.
    """

    def __init__(self, env: gym.Env, success_reward: float = 0.0, failure_reward: float = -1.0):
        super().__init__(env)
        self.success_reward = float(success_reward)
        self.failure_reward = float(failure_reward)

    def step(self, action):
        obs, _reward, terminated, truncated, info = self.env.step(action)
        if "is_success" not in info:
            raise KeyError(
                "SparseReward needs info['is_success'] from the wrapped env; wrap it in SuccessInfo first"
            )
        reward = self.success_reward if info["is_success"] else self.failure_reward
        return obs, reward, terminated, truncated, info


class ActionRepeat(gym.Wrapper):
    """Repeats each action ``repeat`` times, summing rewards and stopping early at the episode's end.

    The returned observation and info are those of the last inner step, so ``info["is_success"]``
    says whether the observation the agent receives is a success.
    """

    def __init__(self, env: gym.Env, repeat: int):
        super().__init__(env)
        if int(repeat) < 1:
            raise ValueError(f"repeat must be >= 1, got {repeat}")
        self.repeat = int(repeat)

    def step(self, action) -> tuple[Any, SupportsFloat, bool, bool, dict]:
        total = 0.0
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
        return obs, total, terminated, truncated, info


def _default_model_data(env: gym.Env):
    base: Any = env.unwrapped  # a MuJoCo env: model and data are its own attributes
    return base.model, base.data


class MultiCameraObservation(gym.ObservationWrapper):
    """Replaces the observation by a Dict of uint8 ``H x W x 3`` images from several MuJoCo cameras.

    The inner observation (the low-dimensional state) stays available in ``info["state"]`` when the
    inner env has :class:`SuccessInfo`. The renderer is created on first use, so the wrapper can be
    built (and pickled into a subprocess) before any GL context exists, and it is rebuilt when the
    simulator's model object changes (robosuite with ``hard_reset=True``).

    :param env: a MuJoCo-based environment
    :param cameras: observation key -> :class:`~sb3_raif.envs.rendering.FreeCamera` or model camera name
    :param image_size: side of the square images (a multiple of 16)
    :param model_data_fn: ``env -> (MjModel, MjData)``; default ``env.unwrapped.model, env.unwrapped.data``
    :param before_render: optional ``env -> None`` called before rendering (e.g. to move goal markers)
    :param render_mode: ``"rgb_array"`` makes :meth:`render` return the cameras side by side
    :param hidden_geom_groups: MuJoCo geom groups not to draw (e.g. collision meshes)
    """

    def __init__(
        self,
        env: gym.Env,
        cameras: Mapping[str, CameraSpec],
        image_size: int = 64,
        model_data_fn: Callable[[gym.Env], tuple[Any, Any]] | None = None,
        before_render: Callable[[gym.Env], None] | None = None,
        render_mode: str | None = None,
        hidden_geom_groups: tuple[int, ...] = (),
    ):
        super().__init__(env)
        self._hidden_geom_groups = tuple(hidden_geom_groups)
        self.image_size = check_image_size(image_size)
        self.cameras = dict(cameras)
        self._model_data_fn = model_data_fn or _default_model_data
        self._before_render = before_render
        self._renderer: MultiCameraRenderer | None = None
        self._last: dict[str, np.ndarray] | None = None
        box = spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8)
        self.observation_space = spaces.Dict({key: box for key in self.cameras})
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._render_mode = render_mode
        # Validate camera names now rather than at the first step.
        check_cameras(self._model_data_fn(self.env)[0], self.cameras)

    @property
    def render_mode(self) -> str | None:  # type: ignore[override]  # gymnasium: a writable attribute
        return self._render_mode

    def observation(self, observation: Any) -> dict[str, np.ndarray]:
        model, data = self._model_data_fn(self.env)
        if self._renderer is None or self._renderer.model is not model:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = MultiCameraRenderer(
                model, self.cameras, self.image_size, self.image_size, self._hidden_geom_groups
            )
        if self._before_render is not None:
            self._before_render(self.env)
        self._last = self._renderer.render(data)
        return self._last

    def render(self) -> np.ndarray | None:
        if self._render_mode is None:
            return None
        if self._last is None:
            raise RuntimeError("call reset() before render()")
        return np.concatenate(list(self._last.values()), axis=1)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()


class EpisodeSuccess(gym.Wrapper):
    """Adds ``info["episode_success"]``: whether any agent step of the episode so far had ``is_success``.

    An episode of a task that continues after success (Meta-World, robosuite) counts as solved when
    it reached the goal once, as the authors' success rate counts it and as M+ takes episodes with at
    least one success step; ``is_success`` of the last step alone would miss an agent that reaches the
    goal and moves on. SB3's ``Monitor(info_keywords=("episode_success",))`` records it per episode.
    Place it outside :class:`ActionRepeat`, so that it sees the steps the agent sees. The reset
    observation does not count (no step has been taken).
    """

    KEY = "episode_success"

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._solved = False

    def _mark(self, info: dict) -> None:
        if "is_success" not in info:
            raise KeyError(
                "EpisodeSuccess needs info['is_success'] from the wrapped env; wrap it in SuccessInfo first"
            )
        self._solved = self._solved or bool(info["is_success"])
        info[self.KEY] = self._solved

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._solved = False  # a start state is no success step: the agent has not acted yet
        info[self.KEY] = False
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._mark(info)
        return obs, reward, terminated, truncated, info


class CheckedAction(gym.Wrapper):
    """Rejects actions of the wrong shape or with NaN/inf with a clear error, before they reach physics.

    Without it a NaN action silently poisons a MuJoCo simulation and a wrongly shaped one fails deep
    inside the simulator with an unrelated message.
    """

    def step(self, action):
        space = self.action_space
        if isinstance(space, spaces.Box):
            arr = np.asarray(action)
            if arr.shape != space.shape:
                raise ValueError(
                    f"{self.spec.id if self.spec else type(self.unwrapped).__name__}: expected an action "
                    f"of shape {space.shape} (Box [{space.low.min()}, {space.high.max()}]), "
                    f"got shape {arr.shape}"
                )
            if not np.issubdtype(arr.dtype, np.number):
                raise TypeError(f"expected a numeric action, got dtype {arr.dtype}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"action contains NaN or inf: {arr}")
            action = arr.astype(space.dtype, copy=False)
        return self.env.step(action)
