"""How far a Meta-World agent gets towards its task, by the simulator's own measures.

    python experiments/metaworld/progress.py MODEL.zip --env sb3_raif/MetaWorld-handle-pull-v0 > progress.md

The sparse reward says only whether an episode succeeded. Meta-World's info says more, and this
script reads it over new resets (seeds 20,000 on) for the agent (its actor's mode and sampled),
the uniformly random policy and the task's scripted expert (acting on ``info["state"]``): the
share of episodes that succeed; the closest the hand comes to the object (the state's hand and
first-object positions); the share of episodes where Meta-World flags ``near_object``; how much
of the object's distance to its target is left at the end (``obj_to_target``, as a share of the
first step's); and the highest shaped reward an episode reaches (``unscaled_reward``, 0 to 10,
which Meta-World's tasks give 10 at the goal).

``--policies sampled --first-seed 20010 --episodes 20`` plays only the sampled agent on the next
20 resets. Each policy's episodes start from ``set_random_seed(first seed)``, so a sampled row
repeats on the same machine.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np

import sb3_raif  # noqa: F401  (env ids)
from sb3_raif import RAIF
from sb3_raif.envs.metaworld import scripted_policy
from sb3_raif.report.saved_model import algorithm_of

HAND, OBJECT = slice(0, 3), slice(4, 7)  # positions in Meta-World's 39-dimensional state
FIRST_SEED = 20_000

Act = Callable[[object, dict], np.ndarray]  # (observation, last info) -> action


def episode(env: gym.Env, act: Act, seed: int, reset: Callable[[], None] = lambda: None) -> dict[str, float]:
    """One episode's measures (see the module docstring)."""
    obs, info = env.reset(seed=seed)
    reset()
    closest, near, success, best = np.inf, False, False, 0.0
    start_gap = last_gap = None
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(act(obs, info))
        state = np.asarray(info["state"])
        closest = min(closest, float(np.linalg.norm(state[HAND] - state[OBJECT])))
        near = near or info.get("near_object", 0.0) > 0.5
        success = success or bool(info.get("is_success", False))
        best = max(best, float(info.get("unscaled_reward", 0.0)))
        last_gap = float(info["obj_to_target"])
        start_gap = last_gap if start_gap is None else start_gap
        done = terminated or truncated
    left = last_gap / start_gap if start_gap else 0.0
    return {"success": success, "closest": closest, "near": near, "left": left, "best": best}


def agent_act(model: RAIF, deterministic: bool) -> tuple[Act, Callable[[], None]]:
    """The agent's policy with its recurrent state carried along, and the reset of that state."""
    carried: dict = {}

    def reset() -> None:
        carried.update(state=None, start=np.ones(1, bool))

    def act(obs, _info) -> np.ndarray:
        batch = {k: v[None] for k, v in obs.items()} if isinstance(obs, dict) else obs[None]
        state, start = carried["state"], carried["start"]
        action, carried["state"] = model.predict(batch, state, start, deterministic=deterministic)
        carried["start"] = np.zeros(1, bool)
        return action[0]

    return act, reset


POLICIES = {  # short name: the table's row label
    "mode": "agent, mode",
    "sampled": "agent, sampled",
    "random": "random",
    "expert": "scripted expert",
}


def policies(model: RAIF, env: gym.Env, first_seed: int) -> dict[str, tuple[Act, Callable[[], None]]]:
    """Each policy of ``POLICIES`` by its short name: its act function and its reset."""
    expert = scripted_policy(env.unwrapped.task)
    space = env.action_space
    space.seed(first_seed)
    return {
        "mode": agent_act(model, deterministic=True),
        "sampled": agent_act(model, deterministic=False),
        "random": (lambda _obs, _info: space.sample(), lambda: None),
        "expert": (
            lambda _obs, info: np.clip(expert.get_action(info["state"]), -1, 1).astype(np.float32),
            lambda: None,
        ),
    }


def table(
    model: RAIF,
    env_id: str,
    n: int,
    first_seed: int = FIRST_SEED,
    names: Sequence[str] = tuple(POLICIES),
) -> str:
    env = gym.make(env_id)
    if not hasattr(env.unwrapped, "metaworld_env"):
        env.close()
        raise ValueError(f"{env_id} is not a Meta-World env (expected sb3_raif/MetaWorld-<task>-v0)")
    lines = [
        f"{env_id}, {n} new resets (seeds {first_seed:,}-{first_seed + n - 1:,})",
        "",
        "| policy | solved | closest hand to object (m) | near_object | obj_to_target left "
        "| best shaped reward |",
        "|---|---|---|---|---|---|",
    ]
    playable = policies(model, env, first_seed)
    for name in names:
        act, reset = playable[name]
        model.set_random_seed(first_seed)  # the sampled agent's draws, repeatable
        runs = [episode(env, act, first_seed + i, reset) for i in range(n)]
        mean = {key: float(np.mean([r[key] for r in runs])) for key in runs[0]}
        solved = sum(r["success"] for r in runs)
        lines.append(
            f"| {POLICIES[name]} | {solved} of {n} | {mean['closest']:.3f} | {mean['near']:.2f} | "
            f"{mean['left']:.2f} | {mean['best']:.2f} |"
        )
    env.close()
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("--env", required=True, help="the agent's env id, e.g. sb3_raif/MetaWorld-push-v0")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=FIRST_SEED, help="the first reset's seed")
    parser.add_argument(
        "--policies", nargs="+", choices=tuple(POLICIES), default=tuple(POLICIES), help="which to play"
    )
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    try:
        model = algorithm_of(args.model).load(args.model, device="cpu")
        print(table(model, args.env, args.episodes, args.first_seed, args.policies))
    except (ValueError, FileNotFoundError) as error:
        parser.error(str(error))


if __name__ == "__main__":
    main()
