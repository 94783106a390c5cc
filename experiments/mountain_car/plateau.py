"""What a plateaued mountain-car agent does, and what its G says where it fails.

    python experiments/mountain_car/plateau.py MODEL.zip > plateau.md

The notes page: ``docs/notes/plateau.md``.

1. Episodes from 20 new resets (seeds 20,000-20,019), with the actor's mode and with samples: the
   start position, success, length and how far the car went each way.
2. From states of an episode that fails the way the plateau does (a start left of -0.585 with the
   action -1 throughout, and a start right of -0.45 the same way), the imagined lambda-return
   ``R_0`` of the agent's own G (eq. 7-8) under the actor, under +1 and under -1 held for the whole
   horizon, its similarity and reward parts summed over H, the critic's ``v(s)``, and how many steps
   +1 held from there really takes to the flag (None: not within 100).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch as th
from torch import nn

import sb3_raif  # noqa: F401  (env ids)
from sb3_raif import RAIF
from sb3_raif.diagnostics.figures import record_episode

ENV_ID = "sb3_raif/PixelMountainCar-v0"
COPIES = 64  # imagined rollouts per start state (latents and actor actions are sampled)


class HeldAction(nn.Module):
    """Stands in for the actor in imagination: the same action at every step."""

    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = value

    def forward(self, feat: th.Tensor):
        value = self.value

        class Held:
            def rsample(self) -> th.Tensor:
                return th.full((feat.shape[0], 1), value)

            def entropy(self) -> th.Tensor:
                return th.zeros(feat.shape[0])

        return Held()


class Positions(gym.Wrapper):
    """Keeps the car's position after the reset and after every step."""

    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        self.xs = [float(self.env.unwrapped.state[0])]
        return out

    def step(self, action):
        out = self.env.step(action)
        self.xs.append(float(self.env.unwrapped.state[0]))
        return out


def play(model: RAIF, seed: int, deterministic: bool) -> tuple[float, bool, int, float, float, float]:
    env = Positions(gym.make(ENV_ID))
    episode = record_episode(model, env, deterministic=deterministic, seed=seed)
    actions, moved = episode.actions[:, 0], env.xs[1:]
    return env.xs[0], episode.success, len(actions), float(np.mean(actions[:10])), min(moved), max(moved)


def episodes_table(model: RAIF, n: int = 20) -> str:
    lines = []
    for deterministic in (True, False):
        rows = sorted(play(model, 20_000 + i, deterministic) for i in range(n))
        name = "mode" if deterministic else "sampled"
        lines += [
            f"### {name}: {sum(r[1] for r in rows)}/{n} solved",
            "",
            "| start x | solved | steps | mean of the first 10 actions | leftmost x | rightmost x |",
            "|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {x0:+.3f} | {int(ok)} | {steps} | {first:+.2f} | {lo:+.2f} | {hi:+.2f} |"
            for x0, ok, steps, first, lo, hi in rows
        ]
        lines.append("")
    return "\n".join(lines)


def held_left_episode(seed: int, steps: int):
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=seed)
    frames, actions, states = [obs], [np.zeros(1, np.float32)], [tuple(env.unwrapped.state)]
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(np.array([-1.0], np.float32))
        frames.append(obs)
        actions.append(np.array([-1.0], np.float32))
        states.append(tuple(env.unwrapped.state))
        if terminated or truncated:
            break
    return np.stack(frames), np.stack(actions), states


def steps_to_flag(seed: int, left_steps: int, limit: int = 100) -> int | None:
    env = gym.make(ENV_ID)
    env.reset(seed=seed)
    for _ in range(left_steps):
        env.step(np.array([-1.0], np.float32))
    for k in range(limit):
        _, _, terminated, truncated, info = env.step(np.array([1.0], np.float32))
        if info.get("is_success"):
            return k + 1
        if terminated or truncated:
            return None
    return None


def posteriors(model: RAIF, frames: np.ndarray, actions: np.ndarray):
    policy = model.policy
    obs, _ = policy.obs_to_tensor(frames)
    length = obs.shape[0]
    first = th.zeros(1, length)
    first[0, 0] = 1
    with th.no_grad():
        embed = policy.world_model.encode_obs(obs).reshape(1, length, -1)
        post, _ = policy.world_model.rssm.observe(embed, th.as_tensor(actions)[None], first, sample=False)
        pref = policy.crspp.observe(embed, first, sample=False)[0] if policy.crspp is not None else None
    return post, pref


def imagined_return(model: RAIF, post, pref, t: int, actor: nn.Module | None):
    policy, behavior = model.policy, model.policy.behavior

    def row(states):
        keys = ("deter", "stoch", "logits")
        return {k: states[k][0, t][None].expand(COPIES, *states[k].shape[2:]).contiguous() for k in keys}

    objective = policy.objective_fn(row(pref) if pref is not None else None)
    normalizer = behavior.return_normalizer
    saved = {k: v.clone() for k, v in normalizer.state_dict().items()}
    own_actor = behavior.actor
    if actor is not None:
        behavior.actor = actor  # nn.Module attribute: replaces the submodule
    try:
        with th.no_grad():
            frozen = [m for m in (policy.crspp, policy.info_gain) if m is not None]
            *_, traj = behavior.losses(
                policy.world_model, row(post), objective_fn=objective, frozen_modules=frozen
            )
    finally:
        behavior.actor = own_actor
        normalizer.load_state_dict(saved)
    terms = {k: float(v.sum(0).mean()) for k, v in objective.terms.items()} if objective is not None else {}
    first_return, value = float(traj["return"][0].mean()), float(traj["value"][0].mean())
    return first_return, value, float(traj["action"].mean()), terms


def returns_table(model: RAIF, name: str, seed: int, steps: int, marks: list[int]) -> str:
    frames, actions, states = held_left_episode(seed, steps)
    post, pref = posteriors(model, frames, actions)
    scale = float(model.policy.behavior.return_normalizer.scale)
    lines = [
        f"### {name} (reset seed {seed}, start x {states[0][0]:+.3f}); return scale S {scale:.3f}",
        "",
        "| after step | x | velocity | critic v(s) | R_0 actor | R_0 +1 | R_0 -1 "
        "| similarity actor / +1 / -1 | reward actor / +1 / -1 | actor's mean action "
        "| +1 from here reaches the flag in |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for t in marks:
        if t >= len(states):
            break
        r_actor, value, mean_action, t_actor = imagined_return(model, post, pref, t, None)
        r_plus, _, _, t_plus = imagined_return(model, post, pref, t, HeldAction(1.0))
        r_minus, _, _, t_minus = imagined_return(model, post, pref, t, HeldAction(-1.0))
        sim = "/".join(f"{d.get('similarity', 0.0):.2f}" for d in (t_actor, t_plus, t_minus))
        rew = "/".join(f"{d.get('reward', 0.0):.2f}" for d in (t_actor, t_plus, t_minus))
        x, v = states[t]
        lines.append(
            f"| {t} | {x:+.3f} | {v:+.4f} | {value:.3f} | {r_actor:.3f} | {r_plus:.3f} | {r_minus:.3f} "
            f"| {sim} | {rew} | {mean_action:+.2f} | {steps_to_flag(seed, t)} |"
        )
    return "\n".join([*lines, ""])


#: where the two held-left episodes are read: steps after the reset
MARKS_LEFT, MARKS_RIGHT = [3, 6, 11, 16, 21, 26, 31, 41, 51], [3, 6, 9, 11, 13, 15, 17, 21]


def main(path: str, resets: int = 20, marks: tuple[list[int], list[int]] = (MARKS_LEFT, MARKS_RIGHT)) -> None:
    th.manual_seed(0)
    model = RAIF.load(path, device="cpu")
    model.policy.set_training_mode(False)
    model.policy.compile_networks = False
    print(f"# {path}\n\n## Episodes from new resets\n")
    print(episodes_table(model, resets))
    env = gym.make(ENV_ID)
    left = right = None
    for seed in range(20_000, 20_200):
        env.reset(seed=seed)
        x0 = env.unwrapped.state[0]
        left = seed if left is None and x0 < -0.585 else left
        right = seed if right is None and x0 > -0.45 else right
    print("## Imagined returns along episodes held at -1\n")
    marks_left, marks_right = marks
    print(returns_table(model, "start left of the valley floor", left, max(marks_left) + 9, marks_left))
    print(returns_table(model, "start right of the valley floor", right, max(marks_right) + 9, marks_right))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("model", help="a saved RAIF (.zip) on pixel mountain car")
    parser.add_argument("--resets", type=int, default=20, help="new resets played each way")
    args = parser.parse_args()
    main(args.model, args.resets)
