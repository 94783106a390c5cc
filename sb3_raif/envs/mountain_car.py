"""Pixel mountain car (paper appendix G): MountainCarContinuous physics, sparse reward, 64x64 frames.

The physics are gymnasium's ``Continuous_MountainCarEnv``; only the picture is ours. gymnasium draws
through pygame at 400x600 and resizes (about 380 frames/s here); :class:`MountainCarRenderer` draws
the 64x64 frame directly with OpenCV over a pre-drawn background, which is more than ten times faster.
The paper's look: dark background, light hill, white car, yellow flag.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv

from sb3_raif.envs.wrappers import (
    ActionRepeat,
    CheckedAction,
    EpisodeSuccess,
    SparseReward,
    SuccessInfo,
    check_image_size,
)

MIN_POSITION = -1.2
MAX_POSITION = 0.6
#: Success: the car's position reaches the flag (appendix G of the paper); it ends the episode.
GOAL_POSITION = 0.45

BACKGROUND = (20, 20, 20)
HILL = (200, 200, 200)
CAR = (255, 255, 255)
FLAG = (255, 220, 0)

# Fixed-point subpixel precision for cv2 polygons: smooth motion at 64 px without antialiasing cost.
_SHIFT = 4
_ONE = 1 << _SHIFT


def hill_height(x: np.ndarray | float) -> np.ndarray | float:
    """Height of the track at position ``x`` (gymnasium's ``sin(3x) * 0.45 + 0.55``)."""
    return np.sin(3 * np.asarray(x)) * 0.45 + 0.55


def _position(env: gym.Env) -> float:
    """The car's position: gymnasium's MountainCarContinuous keeps ``state = (position, velocity)``."""
    base: Any = env.unwrapped
    return float(base.state[0])


class MountainCarRenderer:
    """Draws the mountain car scene at ``size x size`` pixels from the car's position.

    World x in [-1.2, 0.6] spans the width; world height in [0, 1.4] spans the image height with
    the ground at the bottom (row 0 is the top of the image).
    """

    def __init__(self, size: int = 64):
        self.size = size
        self._x_scale = size / (MAX_POSITION - MIN_POSITION)
        self._y_scale = size / 1.4
        self._background = self._draw_background()
        self._car_w = 0.16 * size / 1.8 * 1.25  # pixels, about 7 at 64 px
        self._car_h = self._car_w * 0.5

    def _to_px(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple:
        col = (np.asarray(x) - MIN_POSITION) * self._x_scale
        row = self.size - np.asarray(y) * self._y_scale
        return col, row

    def _draw_background(self) -> np.ndarray:
        img = np.empty((self.size, self.size, 3), np.uint8)
        img[:] = BACKGROUND
        xs = np.linspace(MIN_POSITION, MAX_POSITION, 4 * self.size)
        cols, rows = self._to_px(xs, hill_height(xs))
        top = np.stack([cols, rows], axis=1)
        ground = np.array([[self.size + 1, self.size + 1], [-1, self.size + 1]], dtype=np.float64)
        poly = np.round(np.concatenate([top, ground]) * _ONE).astype(np.int32)
        cv2.fillPoly(img, [poly], HILL, lineType=cv2.LINE_8, shift=_SHIFT)
        # The flag at the goal: a pole and a pennant.
        fx, fy = self._to_px(GOAL_POSITION, hill_height(GOAL_POSITION))
        pole_top = fy - 0.2 * self.size
        cv2.line(
            img,
            (round(fx * _ONE), round(fy * _ONE)),
            (round(fx * _ONE), round(pole_top * _ONE)),
            FLAG,
            max(1, self.size // 64),
            shift=_SHIFT,
        )
        pennant = np.array(
            [
                [fx, pole_top],
                [fx, pole_top + 0.06 * self.size],
                [fx + 0.08 * self.size, pole_top + 0.03 * self.size],
            ]
        )
        cv2.fillConvexPoly(img, np.round(pennant * _ONE).astype(np.int32), FLAG, shift=_SHIFT)
        return img

    def render(self, position: float) -> np.ndarray:
        """Return a new ``size x size x 3`` uint8 frame with the car at ``position``."""
        img = self._background.copy()
        y = 0.55 + 0.45 * math.sin(3 * position)
        col, row = self._to_px(position, y)
        # Track slope in pixel space sets the car's tilt.
        slope = 3 * 0.45 * math.cos(3 * position) * self._y_scale / self._x_scale
        ca, sa = math.cos(math.atan(slope)), math.sin(math.atan(slope))
        w, h = self._car_w / 2, self._car_h
        # Corners in the car frame (x along the track, y up), rotated, then flipped to image rows.
        local = ((-w, 0.0), (w, 0.0), (w, h), (-w, h))
        pts = [(col + lx * ca - ly * sa, row - (lx * sa + ly * ca)) for lx, ly in local]
        cv2.fillConvexPoly(img, np.round(np.array(pts) * _ONE).astype(np.int32), CAR, shift=_SHIFT)
        return img


class MountainCarPixels(gym.ObservationWrapper):
    """Replaces mountain car's ``[position, velocity]`` observation by a rendered uint8 frame."""

    def __init__(self, env: gym.Env, image_size: int = 64, render_mode: str | None = None):
        super().__init__(env)
        self.image_size = check_image_size(image_size)
        self._painter = MountainCarRenderer(self.image_size)
        self.observation_space = spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._render_mode = render_mode
        self._last: np.ndarray | None = None

    @property
    def render_mode(self) -> str | None:  # type: ignore[override]  # gymnasium: a writable attribute
        return self._render_mode

    def observation(self, observation: np.ndarray) -> np.ndarray:
        self._last = self._painter.render(_position(self.env))
        return self._last

    def render(self) -> np.ndarray | None:
        if self._render_mode is None:
            return None
        if self._last is None:
            raise RuntimeError("call reset() before render()")
        return self._last


def _reached_goal(_env: gym.Env, obs: np.ndarray, _info: dict) -> bool:
    return bool(obs[0] >= GOAL_POSITION)


def make_mountain_car(
    image_size: int = 64, action_repeat: int = 2, state: bool = False, render_mode: str | None = None
) -> gym.Env:
    """Build pixel mountain car (``state=False``) or its state twin (``state=True``).

    Both: gymnasium's continuous physics, success at ``x >= 0.45`` ends the episode, ``action_repeat``
    physics steps per agent step, ``info["is_success"]`` and ``info["state"]`` (position, velocity).
    The pixel env gives -1 per physics step and 0 on success (an episode never solved scores -200 over
    100 agent steps); the state twin keeps gymnasium's dense reward for training experts.

    :param image_size: side of the square frame (a multiple of 16)
    :param action_repeat: physics steps per agent step
    :param state: build the state twin (Box(2) observation, dense reward)
    :param render_mode: ``None`` or ``"rgb_array"``
    """
    env: gym.Env = Continuous_MountainCarEnv()
    env = SuccessInfo(env, _reached_goal, terminate_on_success=True)
    if not state:
        env = SparseReward(env, success_reward=0.0, failure_reward=-1.0)
    env = ActionRepeat(env, action_repeat)
    if state:
        env = _StateRender(env, image_size, render_mode)
    else:
        env = MountainCarPixels(env, image_size=image_size, render_mode=render_mode)
    return CheckedAction(EpisodeSuccess(env))


class _StateRender(gym.Wrapper):
    """Gives the state twin the same ``rgb_array`` picture as the pixel env, for videos."""

    def __init__(self, env: gym.Env, image_size: int, render_mode: str | None):
        super().__init__(env)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._render_mode = render_mode
        self._painter = MountainCarRenderer(check_image_size(image_size))

    @property
    def render_mode(self) -> str | None:  # type: ignore[override]  # gymnasium: a writable attribute
        return self._render_mode

    def render(self) -> np.ndarray | None:
        if self._render_mode is None:
            return None
        return self._painter.render(_position(self.env))
