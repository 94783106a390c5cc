"""The actor's distribution along its own mode episodes on 20 new resets (pixel mountain car).

For each model: play the 20 resets of ``plateau.py`` (seeds 20,000-20,019) with the actor's mode,
filter each episode's frames and actions through the world model (posterior, as in training) and
read the actor's pre-tanh mean and std at every visited state. Prints a Markdown table: the std
averaged over all steps, the mean and std at the first step, and the chance that a sampled first
action pushes right (``P(u > 0)`` under ``N(mean, std)``; ``tanh`` keeps the sign).

    python docs/results/mountain_car/rerun_seed1/actor_std.py MODEL.zip [MODEL.zip ...]
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

from sb3_raif import RAIF

_spec = importlib.util.spec_from_file_location("plateau", Path(__file__).with_name("plateau.py"))
plateau = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(plateau)


def actor_along_episode(model: RAIF, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Pre-tanh mean and std ``(T + 1,)`` of the actor at each state of one mode episode."""
    episode = plateau.record_episode(model, gym.make(plateau.ENV_ID), deterministic=True, seed=seed)
    actions = np.concatenate([np.zeros_like(episode.actions[:1]), episode.actions]).astype(np.float32)
    post, _ = plateau.posteriors(model, episode.observations, actions)
    with th.no_grad():
        dist = model.policy.behavior.actor(model.policy.world_model.rssm.get_feat(post)[0])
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
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
