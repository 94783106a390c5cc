"""Environment throughput: agent steps per second with rendering (pixel env) and without (state twin).

Usage::

    python -m sb3_raif.envs.bench                 # one env per suite
    python -m sb3_raif.envs.bench --all           # every registered id
    python -m sb3_raif.envs.bench --ids sb3_raif/PixelMountainCar-v0 --steps 5000
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym

import sb3_raif.envs  # noqa: F401  (registration)
from sb3_raif.envs.registration import pixel_env_ids

DEFAULT_IDS = (
    "sb3_raif/PixelMountainCar-v0",
    "sb3_raif/MetaWorld-button-press-v0",
    "sb3_raif/Robosuite-Door-v0",
    "sb3_raif/Robosuite-Lift-v0",
    "sb3_raif/Fetch-Reach-v0",
    "sb3_raif/Fetch-Push-v0",
)
# Enough steps for a stable figure without making the slow suites take minutes.
DEFAULT_STEPS = {"PixelMountainCar": 5000, "MetaWorld": 300, "Robosuite": 100, "Fetch": 300}
WARMUP = 30  # robosuite compiles numba kernels during its first steps; renderers start lazily


def state_twin(env_id: str) -> str:
    """The id of a pixel env's state twin."""
    return env_id.replace("-v0", "-State-v0")


def steps_per_second(env_id: str, steps: int, seed: int = 0) -> float:
    """Agent steps per second of ``env_id`` under uniformly random actions, resets included."""
    env = gym.make(env_id)
    env.reset(seed=seed)
    env.action_space.seed(seed)

    def run(n: int) -> None:
        for _ in range(n):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if terminated or truncated:
                env.reset()

    run(WARMUP)
    start = time.perf_counter()
    run(steps)
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def default_steps(env_id: str) -> int:
    name = env_id.split("/", 1)[1]
    return next((n for prefix, n in DEFAULT_STEPS.items() if name.startswith(prefix)), 300)


def main(argv: list[str] | None = None) -> list[tuple[str, float, float]]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--ids", nargs="+", default=None, help="pixel env ids to measure")
    parser.add_argument("--all", action="store_true", help="measure every registered pixel env")
    parser.add_argument("--steps", type=int, default=None, help="timed agent steps per env")
    args = parser.parse_args(argv)
    ids = pixel_env_ids() if args.all else (args.ids or list(DEFAULT_IDS))
    rows = []
    print(f"{'env':40s} {'render steps/s':>15s} {'state steps/s':>15s}")
    for env_id in ids:
        n = args.steps or default_steps(env_id)
        pixel = steps_per_second(env_id, n)
        state = steps_per_second(state_twin(env_id), max(n, 1000))
        rows.append((env_id, pixel, state))
        print(f"{env_id:40s} {pixel:15.1f} {state:15.1f}", flush=True)
    return rows


if __name__ == "__main__":
    main()
