"""The actor's distribution along its own mode episodes on 20 new resets (pixel mountain car).

For each model: play the 20 resets of ``plateau.py`` (seeds 20,000-20,019) with the actor's mode,
filter each episode's frames and actions through the world model (posterior, as in training) and
read the actor's pre-tanh mean and std at every visited state. Prints a Markdown table: the std
averaged over all steps, the mean and std at the first step, and the chance that a sampled first
action pushes right (``P(u > 0)`` under ``N(mean, std)``; ``tanh`` keeps the sign).

    python experiments/mountain_car/actor_std.py MODEL.zip [MODEL.zip ...]

The notes page: ``docs/notes/plateau.md``.
"""

from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np
import torch as th

import sb3_raif  # noqa: F401  (env ids)
from sb3_raif import RAIF
from sb3_raif.diagnostics.figures import episode_tensors, record_episode

ENV_ID = "sb3_raif/PixelMountainCar-v0"


def actor_along_episode(model: RAIF, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Pre-tanh mean and std ``(T + 1,)`` of the actor at each state of one mode episode."""
    episode = record_episode(model, gym.make(ENV_ID), deterministic=True, seed=seed)
    obs, action, is_first = episode_tensors(model, episode)
    world_model = model.policy.world_model
    with th.no_grad():
        embed = world_model.encode_obs(obs)[None]
        post, _ = world_model.rssm.observe(embed, action[None], is_first[None], sample=False)
        dist = model.policy.behavior.actor(world_model.rssm.get_feat(post)[0])
    return dist.mean[:, 0].numpy(), dist.std[:, 0].numpy()


def main(paths: list[str], n: int = 20) -> None:
    print("| model | std over steps | first step: pre-tanh mean | first step: std | P(first action > 0) |")
    print("|---|---|---|---|---|")
    for path in paths:
        model = RAIF.load(path, device="cpu")
        runs = [actor_along_episode(model, 20_000 + i) for i in range(n)]
        std_all = np.concatenate([s for _, s in runs]).mean()
        m0 = np.array([m[0] for m, _ in runs])
        s0 = np.array([s[0] for _, s in runs])
        p_right = np.mean([0.5 * (1.0 + math.erf(m / s / math.sqrt(2.0))) for m, s in zip(m0, s0)])
        print(f"| {path} | {std_all:.3f} | {m0.mean():+.2f} | {s0.mean():.3f} | {p_right:.3f} |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("models", nargs="+", help="saved RAIF models (.zip) on pixel mountain car")
    parser.add_argument("--resets", type=int, default=20, help="new resets played per model")
    args = parser.parse_args()
    main(args.models, args.resets)
