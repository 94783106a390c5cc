"""Acting latency of several RAIF settings, measured in one process, their rounds taken in turn.

One acting step is ``model.predict`` with the recurrent state: a frame through the encoder, one
RSSM posterior step and the actor. On a shared 2-core VM the host moves that latency by 1.5x
within a minute, more than most settings differ, so every setting is built in the same process,
and rounds of ``--steps`` predictions alternate between them (A, B, A, B, ...): a drift slows
them alike. The frames are a random-action episode of pixel mountain car, replayed in a loop.

Usage::

    python benchmarks/acting.py "eager: compile_networks=False" "compiled: compile_networks=True"
    python benchmarks/acting.py "sample: acting_latent='sample'" "mode: acting_latent='mode'" --n-envs 4

Each setting is ``"LABEL: KEY=VALUE ..."`` as in ``alternating.py`` (RAIF arguments, preset
fields, policy arguments). The table gives each setting's first call (where ``compile_networks``
compiles the acting step), the median of each round, and the median over all measured steps in
milliseconds, with its ratio to the first setting; ``--json`` writes the per-step times too.
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from typing import Any

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
# the sibling script: its env, its "LABEL: KEY=VALUE ..." settings and their command line
from alternating import ENV_ID, parsed_settings, print_header, settings_parser, write_json

from sb3_raif.hyperparams import split_arguments


def frames(n_envs: int, count: int, seed: int) -> list[np.ndarray]:
    """``count`` observation batches ``(n_envs, ...)`` from random-action episodes of the env."""
    import gymnasium as gym

    import sb3_raif  # noqa: F401  (registers the envs)

    env = gym.make(ENV_ID)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    seen = []
    for _ in range(count * n_envs):
        seen.append(obs)
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return [np.stack(seen[i * n_envs : (i + 1) * n_envs]) for i in range(count)]


def build(values: dict[str, Any], preset: str, seed: int):
    """A RAIF of one setting on pixel mountain car (untrained: latency does not depend on the weights)."""
    import gymnasium as gym

    from sb3_raif import RAIF

    # A small buffer: acting never reads it, and several default-sized ones would not fit in memory.
    arguments = {"buffer_size": 1_000, **split_arguments(values)}
    return RAIF("MultiCamPolicy", gym.make(ENV_ID), preset=preset, seed=seed, **arguments)


def measure(
    settings: list[tuple[str, dict[str, Any]]],
    preset: str,
    rounds: int,
    steps: int,
    n_envs: int,
    seed: int,
) -> list[dict[str, Any]]:
    """Per setting: label, the first call's seconds and the per-step seconds of each round."""
    models = [build(values, preset, seed) for _, values in settings]
    batches = frames(n_envs, 64, seed)
    states: list[Any] = [None] * len(models)
    first: list[float] = []
    for i, model in enumerate(models):
        start = time.perf_counter()
        _, states[i] = model.predict(batches[0], state=None)
        first.append(time.perf_counter() - start)
    times: list[list[list[float]]] = [[] for _ in models]
    for _ in range(rounds):
        for i, model in enumerate(models):
            per_step = []
            for k in range(steps):
                obs = batches[k % len(batches)]
                start = time.perf_counter()
                _, states[i] = model.predict(obs, state=states[i])
                per_step.append(time.perf_counter() - start)
            times[i].append(per_step)
    return [
        {"label": label, "n_envs": n_envs, "first_s": f, "rounds": t}
        for (label, _), f, t in zip(settings, first, times)
    ]


def table(rows: list[dict[str, Any]], warmup: int) -> str:
    """Markdown: first call, per-round medians and the overall median (ms), its ratio to row 0.

    The first ``warmup`` steps of each round are left out (allocator and cache warm-up after the
    other settings ran)."""
    lines = [
        "| setting | envs | first call (s) | round medians (ms) | median (ms) | x |",
        "|---|---|---|---|---|---|",
    ]
    base = None
    for row in rows:
        kept = [r[warmup:] for r in row["rounds"]]
        per_round = ", ".join(f"{1000 * statistics.median(r):.2f}" for r in kept)
        median = 1000 * statistics.median([t for r in kept for t in r])
        base = base or median
        lines.append(
            f"| {row['label']} | {row['n_envs']} | {row['first_s']:.1f} | {per_round} | {median:.2f} "
            f"| {median / base:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = settings_parser(__doc__, "also write the per-step times to this file")
    parser.add_argument("--rounds", type=int, default=4, help="alternating rounds per setting")
    parser.add_argument("--steps", type=int, default=300, help="predictions per round")
    parser.add_argument("--warmup", type=int, default=20, help="steps of each round left out")
    parser.add_argument("--n-envs", type=int, default=1, help="observations per predict call")
    args = parser.parse_args(argv)
    if args.rounds < 1 or args.n_envs < 1 or not 0 <= args.warmup < args.steps:
        parser.error("--rounds and --n-envs must be >= 1, and 0 <= --warmup < --steps")
    settings = parsed_settings(parser, args)
    print_header(args.preset)
    rows = measure(settings, args.preset, args.rounds, args.steps, args.n_envs, args.seed)
    print(table(rows, args.warmup))
    write_json(rows, args.json)


if __name__ == "__main__":
    main()
