"""Figure files of a trained agent: the paper's Figure 3 strip and the open-loop prediction strip.

``python -m sb3_raif.report preferences MODEL ENV --out FILE.png`` calls :func:`preference_figure`;
``make demo`` writes both figures for the episode its agent plays.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch as th

from sb3_raif.common.atomic import atomic_path
from sb3_raif.raif import visualization


class Episode(NamedTuple):
    """One played episode in the env's layout.

    :param observations: ``T + 1`` observations ``(T + 1, ...)``, or a dict of such arrays
    :param actions: the ``T`` actions sent to the env ``(T, A)``
    :param success: whether any step succeeded (``info["is_success"]``; Meta-World and robosuite
        continue after success, so the last step's flag is not the episode's)
    """

    observations: np.ndarray | dict[str, np.ndarray]
    actions: np.ndarray
    success: bool


def record_episode(
    model: Any, env: Any, deterministic: bool = True, max_steps: int | None = None, seed: int | None = 0
) -> Episode:
    """One episode the agent plays in a gymnasium env, its recurrent state carried along.

    :param model: a RAIF (anything with the recurrent ``predict(obs, state, episode_start)``)
    :param env: a gymnasium env (not vectorised) with the model's observation space
    :param deterministic: act with the actor's mode
    :param max_steps: stop after this many steps (``None``: at the episode's end)
    :param seed: reset seed
    """
    obs, _ = env.reset(seed=seed)
    seen, actions = [obs], []
    state, start, success, steps = None, np.ones(1, bool), False, 0
    while max_steps is None or steps < max_steps:
        batch = {k: v[None] for k, v in obs.items()} if isinstance(obs, dict) else obs[None]
        action, state = model.predict(batch, state, start, deterministic=deterministic)
        obs, _, terminated, truncated, info = env.step(action[0])
        seen.append(obs)
        actions.append(np.asarray(action[0], np.float32))
        start, steps = np.zeros(1, bool), steps + 1
        success = success or bool(info.get("is_success", False))
        if terminated or truncated:
            break
    stacked: np.ndarray | dict[str, np.ndarray]
    if isinstance(seen[0], dict):
        stacked = {key: np.stack([o[key] for o in seen]) for key in seen[0]}
    else:
        stacked = np.stack(seen)
    action_dim = int(np.prod(env.action_space.shape))
    return Episode(stacked, np.asarray(actions, np.float32).reshape(-1, action_dim), success)


def episode_tensors(model: Any, episode: Episode):
    """The episode's observations, actions (the buffer's layout: row t holds the action that led
    to ``o_t``, zeros at the reset) and episode-start flags as the model's tensors."""
    policy = model.policy
    obs, _ = policy.obs_to_tensor(episode.observations)
    actions = np.concatenate([np.zeros_like(episode.actions[:1]), episode.actions], axis=0)
    action = th.as_tensor(actions, dtype=th.float32, device=policy.device)
    is_first = th.zeros(action.shape[0], device=policy.device)
    is_first[0] = 1.0
    return obs, action, is_first


def open_loop_strip(
    model: Any, episode: Episode, context: int = 5, frames: int = 10, scale: int = 2
) -> np.ndarray:
    """Real frames, the world model's open-loop prediction after ``context`` frames and their
    difference (three rows per camera) for a played episode.

    :param model: a RAIF or Dreamer
    :param episode: from :func:`record_episode`
    :return: ``(3 * cameras * H * scale, frames * W * scale, 3)`` uint8
    """
    obs, action, is_first = episode_tensors(model, episode)
    batch_obs = {k: v[None] for k, v in obs.items()} if isinstance(obs, dict) else obs[None]
    parts = visualization.open_loop_prediction(
        model.policy, batch_obs, action[None], is_first[None], context=context
    )
    rows = [images[name][0] for images in parts.values() for name in ("truth", "model", "error")]
    return visualization.image_strip(rows, frames=frames, scale=scale)


def preference_alignment(model: Any, episode: Episode) -> dict[str, float]:
    """:func:`sb3_raif.raif.visualization.preference_alignment` over a played episode."""
    obs, action, is_first = episode_tensors(model, episode)
    return visualization.preference_alignment(model.policy, obs, action, is_first)


def preference_strip(
    observations: np.ndarray | dict[str, np.ndarray],
    goals: dict[str, np.ndarray] | Sequence[dict[str, np.ndarray]],
    frames: int = 10,
    scale: int = 2,
) -> np.ndarray:
    """Observations over their goal images: per camera, the observations, then one row per goal set.

    :param observations: ``(T, H, W, 3)`` uint8, or a dict of them per camera
    :param goals: ``{camera: (T, H, W, 3) uint8}`` from ``RAIF.preferred_images``, or a sequence
        of such dicts (one row each, e.g. several modes)
    :param frames: columns (evenly spaced time steps)
    :param scale: nearest-neighbour upscaling factor
    :return: ``((1 + len(goals)) * cameras * H * scale, frames * W * scale, 3)`` uint8
    """
    sets = [goals] if isinstance(goals, Mapping) else list(goals)
    if not sets:
        raise ValueError("preference_strip needs at least one set of goal images")
    rows = []
    for camera in sets[0]:
        seen = observations[camera] if isinstance(observations, dict) else observations
        rows += [np.asarray(seen)] + [goal[camera] for goal in sets]
    return visualization.image_strip(rows, frames=frames, scale=scale)


def write_png(picture: np.ndarray, path: str | Path) -> Path:
    """Write an RGB uint8 picture as a PNG, atomically (a reader never sees half a file)."""
    import cv2

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"expected a .png output path, got {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    bgr = np.ascontiguousarray(picture[..., ::-1])
    ok, data = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {picture.shape} picture as PNG")
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data.tobytes())
    return path


def preference_figure(
    model: Any,
    env: Any,
    path: str | Path,
    mode: str | Sequence[str] = "posterior",
    frames: int = 10,
    scale: int = 2,
    deterministic: bool = True,
    max_steps: int | None = None,
    seed: int | None = 0,
    horizon: int | None = None,
    decoder: str = "auto",
) -> tuple[Path, Episode]:
    """Play one episode and write the Figure-3 strip of it: observations over CRSPP's goal images.

    :param mode: a mode of ``RAIF.preferred_images`` or several (one row each, in that order)
    :param horizon: rollout steps of the ``"ahead"`` mode (default: the model's horizon)
    :param decoder: which decoder renders the goals (``RAIF.preferred_images``)
    :return: the PNG's path and the played episode (``episode.success``: whether it succeeded)
    """
    modes = [mode] if isinstance(mode, str) else list(mode)
    episode = record_episode(model, env, deterministic, max_steps, seed)
    goals = [
        model.preferred_images(episode.observations, mode=m, horizon=horizon, decoder=decoder) for m in modes
    ]
    return write_png(preference_strip(episode.observations, goals, frames, scale), path), episode
