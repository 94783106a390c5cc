"""Milliseconds per RAIF update (world model, behaviour, full) and per acting step, per preset.

Usage::

    python benchmarks/update_speed.py                      # debug and tiny at their default B x T
    python benchmarks/update_speed.py --presets medium --env sb3_raif/MetaWorld-button-press-v0
    python benchmarks/update_speed.py --dreamer            # all R-AIF parts off (the baseline)

The buffer is filled with random-action experience from the env first; timings are medians over
``--repeats`` updates after ``--warmup`` untimed ones. Run nothing else heavy beside it: two
CPU-heavy processes on 2 cores slow each other down several times.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import torch as th

import sb3_raif  # noqa: F401
from sb3_raif import RAIF

DEFAULT_REPEATS = {"debug": 30, "tiny": 5, "small": 3, "medium": 3, "large": 2}


def _median_ms(fn, repeats: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


DREAMER = dict(use_crspp=False, use_ig=False, use_actor_refresh=False, use_positive_buffer=False)


def measure(
    preset: str, env_id: str, repeats: int, warmup: int, seed: int = 0, dreamer: bool = False
) -> dict[str, float]:
    """Timings of one preset at its default batch, in milliseconds (world model includes CRSPP and IG)."""
    env = gym.make(env_id)
    steps = 1024  # at least 2 x T of every preset
    parts = DREAMER if dreamer else {}
    model = RAIF(
        "MultiCamPolicy", env, preset=preset, seed=seed, learning_starts=steps, buffer_size=20_000, **parts
    )
    model.learn(steps)  # random actions only: fills the buffer, no update yet
    policy, buffer = model.policy, model.replay_buffer
    policy.set_training_mode(True)
    b, t = model.batch_size, model.sequence_length
    samples = buffer.sample(b, t)
    post, _ = policy.train_world_model(samples)

    def world_model_update():
        policy.train_world_model(samples)

    def behavior_update():
        policy.train_behavior(post, samples)

    def full_update():
        batch = buffer.sample(b, t)
        start_states, _ = policy.train_world_model(batch)
        policy.train_behavior(start_states, batch)
        policy.behavior.update_slow()

    out = {
        "batch": b,
        "seq": t,
        "world_model_ms": _median_ms(world_model_update, repeats, warmup),
        "behavior_ms": _median_ms(behavior_update, repeats, warmup),
        "update_ms": _median_ms(full_update, repeats, warmup),
    }
    obs, _ = env.reset(seed=seed)
    state = None

    def act():
        nonlocal state
        _, state = model.predict(obs, state=state, deterministic=False)

    out["act_ms"] = _median_ms(act, 300, 20)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--presets", nargs="+", default=["debug", "tiny"])
    parser.add_argument("--env", default="sb3_raif/PixelMountainCar-v0")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--dreamer", action="store_true", help="all R-AIF parts off (DreamerV3-style core)")
    args = parser.parse_args(argv)
    agent = "dreamer (R-AIF parts off)" if args.dreamer else "R-AIF (all parts on)"
    print(f"torch {th.__version__}, {th.get_num_threads()} threads, env {args.env}, {agent}")
    header = ("preset", "B x T", "world model ms", "behaviour ms", "update ms", "act ms")
    print("{:8s} {:>8s} {:>15s} {:>13s} {:>10s} {:>7s}".format(*header))
    for preset in args.presets:
        r = measure(
            preset,
            args.env,
            args.repeats or DEFAULT_REPEATS.get(preset, 3),
            args.warmup,
            dreamer=args.dreamer,
        )
        print(
            f"{preset:8s} {r['batch']:>3d} x {r['seq']:<3d} {r['world_model_ms']:15.1f} "
            f"{r['behavior_ms']:13.1f} {r['update_ms']:10.1f} {r['act_ms']:7.2f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
