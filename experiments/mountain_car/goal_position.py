"""Does the car stand at the flag in a trained agent's goal images, before the real car gets there?

    python experiments/mountain_car/goal_position.py MODEL.zip [MODEL.zip ...] --resets 5 > goal_position.md

The page: ``docs/results.md`` (Figure 3, the long run). A number for what the Figure-3
strips show by eye. For each model and each reset it solves with the actor's mode, it takes the
episode's background (the per-pixel median of its frames: the car moves, the scene does not) and
the place of the car at the flag (the pixels of the last frame, where the episode succeeds, that
differ from that background). Over the first half of the episode, while the real car is still in
the valley, it measures how strongly each goal image (``posterior`` and ``ahead``, through the
auxiliary preference decoder) departs from the background at that place, as a share of how
strongly the real car at the flag does: 1 is a goal with the car as bright at the flag as the real
car, 0 one with the empty slope. The frames themselves over the same steps give the level with no
car there (about 0), and each goal image is also measured at a place of the same size elsewhere on
the slope, the decoder's blur.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import sb3_raif  # noqa: F401  (env ids)
from sb3_raif import RAIF
from sb3_raif.diagnostics.figures import record_episode

ENV_ID = "sb3_raif/PixelMountainCar-v0"
#: a pixel departs from the background where its RGB distance to it is above this (0-765)
THRESHOLD = 60.0


def _image(observations):
    """The camera of a one-camera observation sequence ``(T, H, W, 3)``."""
    if isinstance(observations, dict):
        (only,) = observations.values()
        return only
    return observations


def goal_index(frames: np.ndarray, goals: np.ndarray, steps: int) -> dict[str, float]:
    """How strongly ``goals`` ``(T, H, W, 3)`` show the car where the last of ``frames`` has it.

    :param frames: the episode's observations ``(T, H, W, 3)`` uint8, the last one at the goal
    :param goals: one goal image per frame, same shape
    :param steps: the first ``steps`` time steps are measured
    :return: ``goal`` (the goals' mean departure from the background at the car's place at the
        goal, as a share of the last frame's), ``frames`` (the same for the frames), ``elsewhere``
        (the goals at the same place mirrored left to right: the decoder's departure where no goal
        car is expected), ``pixels`` (the size of the place)
    """
    frames = frames.astype(np.float64)
    background = np.median(frames, axis=0)
    place = np.abs(frames[-1] - background).sum(-1) > THRESHOLD
    if not place.any():
        raise ValueError("the last frame does not differ from the background: no car to look for")
    reference = np.abs(frames[-1] - background).sum(-1)[place].mean()

    def departure(images: np.ndarray, where: np.ndarray) -> float:
        images = images[:steps].astype(np.float64)
        return float(np.abs(images - background).sum(-1)[:, where].mean() / reference)

    return {
        "goal": departure(goals, place),
        "frames": departure(frames, place),
        "elsewhere": departure(goals, place[:, ::-1]),
        "pixels": float(place.sum()),
    }


def measure(model_path: str, resets: int) -> tuple[dict[str, list[float]], int]:
    """The mean :func:`goal_index` of each goal row over the solved resets ``0..resets-1``."""
    model = RAIF.load(model_path, device="cpu")
    env = gym.make(ENV_ID)
    rows: dict[str, list[float]] = {}
    solved = 0
    try:
        for seed in range(resets):
            episode = record_episode(model, env, deterministic=True, seed=seed)
            if not episode.success:
                continue
            solved += 1
            frames = _image(episode.observations)
            steps = len(frames) // 2
            for mode in ("posterior", "ahead"):
                goals = _image(model.preferred_images(episode.observations, mode=mode, decoder="preference"))
                index = goal_index(frames, goals, steps)
                rows.setdefault(mode, []).append(index["goal"])
                rows.setdefault(f"{mode} elsewhere", []).append(index["elsewhere"])
            rows.setdefault("frames", []).append(index["frames"])
    finally:
        env.close()
    return rows, solved


def main(models: list[str], resets: int = 5) -> None:
    print("| model | solved | frames | posterior | ahead | posterior elsewhere | ahead elsewhere |")
    print("|---|---|---|---|---|---|---|")
    for path in models:
        rows, solved = measure(path, resets)
        if not solved:
            print(f"| {path} | 0 of {resets} | | | | | |")
            continue
        cells = [f"{np.mean(rows[k]):.2f}" for k in ("frames", "posterior", "ahead")]
        cells += [f"{np.mean(rows[k]):.2f}" for k in ("posterior elsewhere", "ahead elsewhere")]
        print(f"| {path} | {solved} of {resets} | " + " | ".join(cells) + " |", flush=True)
    print(
        "\nEach cell: the mean departure from the episode's background at the car's place at the flag,"
        " over the first half of each solved episode, as a share of the real car's there (0: no car,"
        " 1: the car); 'elsewhere': the same place mirrored left to right."
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("models", nargs="+", help="saved RAIF agents (.zip) with the preference decoder")
    parser.add_argument("--resets", type=int, default=5, help="reset seeds 0..N-1 (default 5)")
    args = parser.parse_args()
    main(args.models, args.resets)
