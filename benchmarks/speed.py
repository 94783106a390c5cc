"""Speed of the RAIF update: the plain float32 eager baseline against the fast configuration.

Usage::

    python benchmarks/speed.py                      # debug and tiny: baseline, fast, and their ratio
    python benchmarks/speed.py --presets tiny       # one preset
    python benchmarks/speed.py --baseline           # the baseline only
    python benchmarks/speed.py --fast               # the fast configuration only
    python benchmarks/speed.py --no-compile         # the fast configuration without torch.compile
    python benchmarks/speed.py --all                # baseline, fast and fast+compile
    python benchmarks/speed.py --dreamer            # all R-AIF parts off (the DreamerV3-style core)
    python benchmarks/speed.py --batch-size 8       # B sequences per update instead of the preset's
    python benchmarks/speed.py --sequence-length 32 # T steps per sequence instead of the preset's
    python benchmarks/speed.py --policy-kwargs preference_decoder=True preference_decoder_stride=1
    python benchmarks/speed.py --env sb3_raif/MetaWorld-reach-v0 --presets medium tiny --fast

Configurations (RAIF arguments):

* baseline: ``precision="float32", fused_kernels=False, compile_networks=False,
  tune_cpu=False``: plain float32 eager PyTorch with the default allocator;
* fast: ``precision="auto"`` (bf16 conv encoder/decoder where the CPU or GPU has native bf16),
  ``fused_kernels=True``, ``tune_cpu=True`` (the RAIF defaults);
* fast+compile: fast plus ``compile_networks=True`` (``torch.compile`` of the conv stacks and the
  IG kernels): the fastest configuration, measured by default when a C++ compiler is found.

Each configuration runs in a fresh Python process (the allocator setting is process-wide and
cannot be undone, and peak RSS is per process), one after the other, never side by side: two
CPU-heavy processes on 2 cores slow each other down several times. The configurations alternate
for ``--rounds`` rounds and every number is the median over them. Per preset at its default
``B x T`` it measures: milliseconds per full update (median) and per part (world model with
CRSPP and the IG ensemble's own step; behaviour with the IG term; the IG alone: its training step
plus eq. 13 forward and backward on the imagined states), acting latency per step, env steps per
second of ``learn()`` on pixel mountain car at the default train ratio, peak RSS, and achieved
GFLOP/s (matmul and convolution FLOPs of one update from ``torch.utils.flop_counter``, divided by
the median update time), and the env's own step (``env``: milliseconds per random-action step while
the buffer fills, rendering included). ``--env`` measures another pixel env id (pixel mountain car
by default). The output ends with one line per preset::

    speed preset=tiny baseline_ms=... fast_ms=... speedup=... act_ms=... env_ms=...
        s_per_step=... fast_config=...

where ``s_per_step`` is the seconds of training per env step that follow from them at the default
train ratio: ``(env + act + update * train_ratio / (B * T)) / 1000`` (one update replays ``B * T``
rows, the train ratio is rows replayed per env step), of the fastest configuration measured.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from typing import Any

from sb3_raif.hyperparams import key_values, split_arguments

_FAST = dict(precision="auto", fused_kernels=True, tune_cpu=True)
CONFIGS: dict[str, dict[str, Any]] = {
    "baseline": dict(precision="float32", fused_kernels=False, tune_cpu=False, compile_networks=False),
    "fast": dict(_FAST, compile_networks=False),
    "fast+compile": dict(_FAST, compile_networks=True),
}
ENV_ID = "sb3_raif/PixelMountainCar-v0"
REPEATS = {"debug": 20, "tiny": 8, "small": 4, "medium": 4, "large": 2}
LEARN_UPDATES = {"debug": 40, "tiny": 6, "small": 4, "medium": 4, "large": 2}


def _median_ms(fn, repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000.0 * statistics.median(times)


DREAMER = dict(use_crspp=False, use_ig=False, use_actor_refresh=False, use_positive_buffer=False)


def measure(
    preset: str,
    config: str,
    env_id: str = ENV_ID,
    seed: int = 0,
    dreamer: bool = False,
    batch_size: int | None = None,
    sequence_length: int | None = None,
    policy_kwargs: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """All numbers of one preset under one configuration (run in a child process)."""
    import gymnasium as gym
    import torch as th
    from torch.utils.flop_counter import FlopCounterMode

    import sb3_raif  # noqa: F401
    from sb3_raif import RAIF
    from sb3_raif.common.mkl_vendor import mkl_fast_kernels

    # --policy-kwargs as RAIF takes them: the preset fields in preset_kwargs, the rest in policy_kwargs
    kwargs = dict(CONFIGS[config], **(DREAMER if dreamer else {}), **split_arguments(policy_kwargs or {}))
    if batch_size is not None:
        kwargs["batch_size"] = batch_size
    if sequence_length is not None:
        kwargs["sequence_length"] = sequence_length
    env = gym.make(env_id)
    fill = 1024  # at least 2 x T of every preset
    model = RAIF(
        "MultiCamPolicy",
        env,
        preset=preset,
        seed=seed,
        learning_starts=fill,
        buffer_size=20_000,
        **kwargs,
    )
    start = time.perf_counter()
    model.learn(fill)  # random actions only: fills the buffer, no update yet
    env_ms = 1000.0 * (time.perf_counter() - start) / fill
    policy, buffer = model.policy, model.replay_buffer
    policy.set_training_mode(True)
    b, t = model.batch_size, model.sequence_length
    repeats = REPEATS.get(preset, 3)

    def full_update() -> None:
        batch = buffer.sample(b, t)
        starts, _ = policy.train_world_model(batch)
        policy.train_behavior(starts, batch)
        policy.behavior.update_slow()

    out: dict[str, Any] = {
        "preset": preset,
        "config": config,
        "batch": b,
        "seq": t,
        "threads": th.get_num_threads(),
        "mkl_fast_kernels": mkl_fast_kernels(),
        "env_id": env_id,
        "train_ratio": model.train_ratio,
        "env_ms": env_ms,
    }
    out["update_ms"] = _median_ms(full_update, repeats, warmup=2)
    samples = buffer.sample(b, t)
    starts, _ = policy.train_world_model(samples)
    out["world_model_ms"] = _median_ms(lambda: policy.train_world_model(samples), repeats)
    out["behavior_ms"] = _median_ms(lambda: policy.train_behavior(starts, samples), repeats)
    if policy.info_gain is not None:
        out["ig_ms"] = _median_ms(lambda: _info_gain_step(policy, starts, samples), repeats)
    with FlopCounterMode(display=False) as counter:
        full_update()
    out["gflop_per_update"] = counter.get_total_flops() / 1e9
    out["gflops"] = out["gflop_per_update"] / (out["update_ms"] / 1000.0)

    obs, _ = env.reset(seed=seed)
    state = None

    def act() -> None:
        nonlocal state
        _, state = model.predict(obs, state=state, deterministic=False)

    out["act_ms"] = _median_ms(act, 300, warmup=20)
    # learn() at the default train ratio: env steps, acting and updates together.
    steps = int(LEARN_UPDATES.get(preset, 4) * b * t / model.train_ratio)
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    out["learn_steps_per_s"] = steps / (time.perf_counter() - start)
    out["learn_steps"] = steps
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def seconds_per_step(row: dict[str, Any]) -> float:
    """Seconds of training per env step at the run's train ratio: the env's step, the acting step
    and the share of an update (one update replays ``B * T`` rows; the ratio is rows per env step)."""
    updates_per_step = row["train_ratio"] / (row["batch"] * row["seq"])
    return (row["env_ms"] + row["act_ms"] + row["update_ms"] * updates_per_step) / 1000.0


def _info_gain_step(policy, starts, samples) -> None:
    """The IG's own cost: its training step and eq. 13 forward + backward on H x B x T states."""
    import torch as th

    from sb3_raif.common.networks import frozen

    ens = policy.info_gain
    feat, action, target, valid = ens.training_pairs(starts, samples.action, samples.is_first)
    loss, _ = ens.loss(feat, action, target, mask=valid)
    policy.info_gain_optimizer.zero_grad(set_to_none=True)
    loss.backward()
    policy.info_gain_optimizer.step()
    h = policy.preset.imagination_horizon
    n = samples.action.shape[0] * samples.action.shape[1]
    imagined = th.randn(h, n, ens.feat_dim, requires_grad=True)
    actions = th.rand(h, n, ens.action_dim, requires_grad=True)
    with frozen(ens):
        ig = ens.info_gain(imagined, actions, fused=policy.fused_kernels, compiled=policy.compile_networks)
        ig.mean().backward()


def _run_child(
    preset: str,
    config: str,
    env_id: str,
    dreamer: bool,
    batch_size: int | None = None,
    sequence_length: int | None = None,
    policy_kwargs: list[str] | None = None,
) -> dict[str, Any]:
    cmd = [sys.executable, os.path.abspath(__file__), "--_child", config, "--presets", preset]
    cmd += ["--env", env_id]
    cmd += ["--policy-kwargs", *policy_kwargs] if policy_kwargs else []
    cmd += ["--dreamer"] if dreamer else []
    cmd += ["--batch-size", str(batch_size)] if batch_size is not None else []
    cmd += ["--sequence-length", str(sequence_length)] if sequence_length is not None else []
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        raise RuntimeError(f"{config} run for {preset} failed:\n{done.stderr[-4000:]}")
    return json.loads(lines[-1])


def _median_row(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-number median over the rounds of one configuration (the rounds kept under ``runs``)."""
    out = dict(rows[0])
    for key, value in rows[0].items():
        if isinstance(value, float):
            out[key] = statistics.median(r[key] for r in rows)
    out["runs"] = rows
    return out


def _print_row(r: dict[str, Any]) -> None:
    ig = f"{r['ig_ms']:8.1f}" if "ig_ms" in r else f"{'-':>8s}"
    print(
        f"{r['preset']:7s} {r['config']:13s} {r['batch']:>3d} x {r['seq']:<3d} {r['update_ms']:9.1f} "
        f"{r['world_model_ms']:8.1f} {r['behavior_ms']:9.1f} {ig} {r['act_ms']:7.2f} "
        f"{r['learn_steps_per_s']:9.1f} {r['peak_rss_mb']:8.0f} {r['gflops']:8.1f} {r['env_ms']:7.2f}",
        flush=True,
    )


def _measure_rounds(args: argparse.Namespace, configs: list[str]) -> list[dict[str, Any]]:
    """Every configuration of every preset, alternating for ``args.rounds`` rounds; one median row
    per (preset, configuration), printed as it is done."""
    results: list[dict[str, Any]] = []
    child = (args.env, args.dreamer, args.batch_size, args.sequence_length, args.policy_kwargs)
    for preset in args.presets:
        runs: dict[str, list[dict[str, Any]]] = {config: [] for config in configs}
        for _ in range(max(args.rounds, 1)):
            for config in configs:
                runs[config].append(_run_child(preset, config, *child))
        for config in configs:
            row = _median_row(runs[config])
            results.append(row)
            _print_row(row)
    return results


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--presets", nargs="+", default=["debug", "tiny"])
    parser.add_argument("--env", default=ENV_ID, help=f"pixel env id (default {ENV_ID})")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--baseline", action="store_true", help="measure the float32 eager baseline only")
    mode.add_argument("--fast", action="store_true", help="measure the fast configuration only")
    parser.add_argument(
        "--no-compile", action="store_true", help="the fast configuration without torch.compile"
    )
    parser.add_argument("--all", action="store_true", help="measure baseline, fast and fast+compile")
    parser.add_argument("--dreamer", action="store_true", help="all R-AIF parts off (DreamerV3-style core)")
    parser.add_argument(
        "--rounds",
        type=int,
        default=2,
        help="alternate the configurations this many times and report medians (this VM's speed drifts "
        "by up to 15 %% between runs, so the configurations are interleaved)",
    )
    parser.add_argument(
        "--batch-size", type=int, default=None, help="sequences per update (default: the preset's B)"
    )
    parser.add_argument(
        "--sequence-length", type=int, default=None, help="steps per sequence (default: the preset's T)"
    )
    parser.add_argument(
        "--policy-kwargs",
        nargs="+",
        default=None,
        metavar="KEY=VALUE",
        help="policy arguments or preset fields, e.g. preference_decoder=True kl_dyn=0.4 (Python literals)",
    )
    parser.add_argument("--json", default=None, help="also write all results to this JSON file")
    parser.add_argument("--_child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    try:
        policy_kwargs = key_values(args.policy_kwargs or [], "--policy-kwargs")
    except ValueError as err:
        parser.error(str(err))

    if args._child is not None:
        if args._child not in CONFIGS:
            parser.error(f"unknown configuration {args._child!r}; valid: {', '.join(CONFIGS)}")
        row = measure(
            args.presets[0],
            args._child,
            env_id=args.env,
            dreamer=args.dreamer,
            batch_size=args.batch_size,
            sequence_length=args.sequence_length,
            policy_kwargs=policy_kwargs,
        )
        print(json.dumps(row), flush=True)
        return

    has_compiler = any(shutil.which(cc) for cc in ("g++", "c++", "clang++"))  # torch.compile on CPU
    fast = "fast" if args.no_compile or not has_compiler else "fast+compile"
    configs = ["baseline"] if args.baseline else [fast] if args.fast else ["baseline", fast]
    if args.all:
        configs = ["baseline", "fast", "fast+compile"]
    import torch as th

    agent = "R-AIF parts off (dreamer)" if args.dreamer else "R-AIF with all parts on"
    agent += f", policy_kwargs {policy_kwargs}" if policy_kwargs else ""
    from sb3_raif.common.mkl_vendor import describe_mkl

    threads = th.get_num_threads()
    print(f"torch {th.__version__}, {threads} threads, {describe_mkl()}, env {args.env}, {agent}")
    header = (
        "preset",
        "config",
        "B x T",
        "update",
        "wm+crspp",
        "behaviour",
        "ig",
        "act",
        "learn/s",
        "rss MB",
        "GFLOP/s",
        "env",
    )
    columns = "{:7s} {:13s} {:>9s} {:>9s} {:>8s} {:>9s} {:>8s} {:>7s} {:>9s} {:>8s} {:>8s} {:>7s}"
    print(columns.format(*header))
    print(
        "(milliseconds unless noted; learn/s = env steps per second of learn() at the default train ratio; "
        "env = one env step with a random action, rendering included)"
    )
    results = _measure_rounds(args, configs)
    summary = []
    for preset in args.presets:
        by_config = {r["config"]: r for r in results if r["preset"] == preset}
        base = by_config.get("baseline")
        quick = by_config.get(fast)
        parts = [f"speed preset={preset}"]
        if base is not None:
            parts.append(f"baseline_ms={base['update_ms']:.1f}")
        if quick is not None:
            parts.append(f"fast_ms={quick['update_ms']:.1f}")
        if base is not None and quick is not None:
            parts.append(f"speedup={base['update_ms'] / quick['update_ms']:.2f}")
        best: dict[str, Any] = quick or base  # type: ignore[assignment]
        parts.append(f"act_ms={best['act_ms']:.2f}")
        parts.append(f"env_ms={best['env_ms']:.2f}")
        parts.append(f"s_per_step={seconds_per_step(best):.3f}")
        if quick is not None:
            parts.append(f"fast_config={fast}")
        summary.append(" ".join(parts))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=2)
    for line in summary:
        print(line)


if __name__ == "__main__":
    main()
