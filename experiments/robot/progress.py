"""How far a robot agent gets towards its task, by the simulator's own measures.

    python experiments/robot/progress.py MODEL.zip --env sb3_raif/MetaWorld-handle-pull-v0 > progress.md
    python experiments/robot/progress.py MODEL.zip --env sb3_raif/Robosuite-Door-v0 > progress.md

The sparse reward says only whether an episode succeeded. The simulator's state says more, and this
script reads it over new resets (seeds 20,000 on) for the agent (its actor's mode and sampled), the
uniformly random policy and the task's scripted expert (acting on ``info["state"]``): the share of
episodes that succeed, and per suite

- Meta-World: the closest the hand comes to the object (the state's hand and first-object
  positions); the share of episodes where Meta-World flags ``near_object``; how much of the
  object's distance to its target is left at the end (``obj_to_target``, as a share of the first
  step's); the highest shaped reward an episode reaches (``unscaled_reward``, 0 to 10, which
  Meta-World's tasks give 10 at the goal);
- robosuite Door: the closest the hand comes to the handle; the widest the lever turns (the latch
  opens as it goes down); the widest the door swings (robosuite counts a success from 0.3 rad);
- robosuite Lift: the closest the hand comes to the cube; the highest the cube rises above where it
  lay (robosuite counts a success above 0.04 m).

``--policies sampled --first-seed 20010 --episodes 20`` plays only the sampled agent on the next
20 resets; ``--max-steps 150`` cuts every episode at 150 agent steps. Each policy's episodes
start from ``set_random_seed(first seed)``, so a sampled row repeats on the same machine.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from typing import NamedTuple

import gymnasium as gym
import numpy as np

import sb3_raif  # noqa: F401  (env ids)
from sb3_raif import RAIF
from sb3_raif.envs import metaworld, robosuite
from sb3_raif.report.saved_model import algorithm_of

HAND, OBJECT = slice(0, 3), slice(4, 7)  # positions in Meta-World's 39-dimensional state
FIRST_SEED = 20_000

Act = Callable[[object, dict], np.ndarray]  # (observation, last info) -> action
Measure = Callable[[list[dict]], tuple[float, ...]]  # one episode's step infos -> its measures


class Suite(NamedTuple):
    """What the table shows for one suite's tasks."""

    columns: tuple[str, ...]  #: the measures' column titles
    formats: tuple[str, ...]  #: each mean measure's format
    measure: Measure
    expert: Callable[[np.ndarray], np.ndarray]  #: state -> action


def _distance(infos: list[dict], a: slice, b: slice) -> float:
    """The closest two parts of the state come over an episode."""
    return min(float(np.linalg.norm(i["state"][a] - i["state"][b])) for i in infos)


def metaworld_measures(infos: list[dict]) -> tuple[float, ...]:
    start, end = float(infos[0]["obj_to_target"]), float(infos[-1]["obj_to_target"])
    return (
        _distance(infos, HAND, OBJECT),
        float(any(i.get("near_object", 0.0) > 0.5 for i in infos)),
        end / start if start else 0.0,
        max(float(i.get("unscaled_reward", 0.0)) for i in infos),
    )


def door_measures(infos: list[dict]) -> tuple[float, ...]:
    part = robosuite.STATE_PARTS["Door"]
    return (
        _distance(infos, part["eef"], part["handle"]),
        max(float(i["state"][part["lever"]]) for i in infos),
        max(float(i["state"][part["hinge"]]) for i in infos),
    )


def lift_measures(infos: list[dict]) -> tuple[float, ...]:
    cube = robosuite.STATE_PARTS["Lift"]["cube"]
    heights = [float(i["state"][cube][2]) for i in infos]
    return _distance(infos, robosuite.STATE_PARTS["Lift"]["eef"], cube), max(heights) - heights[0]


def suite_of(env: gym.Env) -> Suite:
    """The table's measures for ``env``'s task; ``ValueError`` if its suite has none here."""
    base = env.unwrapped
    if hasattr(base, "metaworld_env"):
        expert = metaworld.scripted_policy(base.task)
        return Suite(
            ("closest hand to object (m)", "near_object", "obj_to_target left", "best shaped reward"),
            (".3f", ".2f", ".2f", ".2f"),
            metaworld_measures,
            expert.get_action,
        )
    task = getattr(base, "task", None) if hasattr(base, "robosuite_env") else None
    if task == "Door":
        columns = ("closest hand to handle (m)", "widest lever (rad)", "widest door (rad)")
        return Suite(columns, (".3f", ".2f", ".2f"), door_measures, robosuite.scripted_policy(task))
    if task == "Lift":
        columns = ("closest hand to cube (m)", "highest cube rise (m)")
        return Suite(columns, (".3f", ".3f"), lift_measures, robosuite.scripted_policy(task))
    raise ValueError(
        f"{env.spec.id if env.spec else base} has no progress measures here (expected "
        "sb3_raif/MetaWorld-<task>-v0, sb3_raif/Robosuite-Door-v0 or sb3_raif/Robosuite-Lift-v0)"
    )


def episode(
    env: gym.Env, act: Act, seed: int, measure: Measure, reset: Callable[[], None] = lambda: None
) -> tuple[bool, tuple[float, ...]]:
    """One episode: whether it succeeded, and its measures."""
    obs, info = env.reset(seed=seed)
    reset()
    infos, done = [], False
    while not done:
        obs, _, terminated, truncated, info = env.step(act(obs, info))
        infos.append(info)
        done = terminated or truncated
    return any(bool(i.get("is_success", False)) for i in infos), measure(infos)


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


def policies(
    model: RAIF, env: gym.Env, expert: Callable[[np.ndarray], np.ndarray], first_seed: int
) -> dict[str, tuple[Act, Callable[[], None]]]:
    """Each policy of ``POLICIES`` by its short name: its act function and its reset."""
    space = env.action_space
    space.seed(first_seed)
    return {
        "mode": agent_act(model, deterministic=True),
        "sampled": agent_act(model, deterministic=False),
        "random": (lambda _obs, _info: space.sample(), lambda: None),
        "expert": (
            lambda _obs, info: np.clip(expert(info["state"]), -1, 1).astype(np.float32),
            lambda: None,
        ),
    }


def table(
    model: RAIF,
    env_id: str,
    n: int,
    first_seed: int = FIRST_SEED,
    names: Sequence[str] = tuple(POLICIES),
    max_steps: int | None = None,
) -> str:
    env = gym.make(env_id, **({} if max_steps is None else {"max_episode_steps": max_steps}))
    try:
        suite = suite_of(env)
        cut = "" if max_steps is None else f", cut at {max_steps:,} agent steps"
        lines = [
            f"{env_id}, {n} new resets (seeds {first_seed:,}-{first_seed + n - 1:,}){cut}",
            "",
            "| policy | solved | " + " | ".join(suite.columns) + " |",
            "|---|---|" + "---|" * len(suite.columns),
        ]
        playable = policies(model, env, suite.expert, first_seed)
        for name in names:
            act, reset = playable[name]
            model.set_random_seed(first_seed)  # the sampled agent's draws, repeatable
            runs = [episode(env, act, first_seed + i, suite.measure, reset) for i in range(n)]
            solved = sum(success for success, _ in runs)
            means = np.mean([measures for _, measures in runs], axis=0)
            cells = [format(float(m), f) for m, f in zip(means, suite.formats, strict=True)]
            lines.append(f"| {POLICIES[name]} | {solved} of {n} | " + " | ".join(cells) + " |")
    finally:
        env.close()
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument(
        "--env",
        required=True,
        help="the agent's env id, e.g. sb3_raif/MetaWorld-push-v0, sb3_raif/Robosuite-Door-v0",
    )
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=FIRST_SEED, help="the first reset's seed")
    parser.add_argument(
        "--policies", nargs="+", choices=tuple(POLICIES), default=tuple(POLICIES), help="which to play"
    )
    parser.add_argument(
        "--max-steps", type=int, help="cut each episode at this many agent steps (default: the env's)"
    )
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    if args.max_steps is not None and args.max_steps < 1:
        parser.error(f"--max-steps must be at least 1, got {args.max_steps}")
    try:
        model = algorithm_of(args.model).load(args.model, device="cpu")
        print(table(model, args.env, args.episodes, args.first_seed, args.policies, args.max_steps))
    except (ValueError, FileNotFoundError) as error:
        parser.error(str(error))


if __name__ == "__main__":
    main()
