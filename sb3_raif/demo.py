"""The main job end to end: expert, seed data, R-AIF on pixel mountain car, table and pictures.

Usage: ``python -m sb3_raif.demo [--out demo_output] [--steps N] [--preset tiny]`` (``make demo``).

The agent's settings are those of ``raif.yml``'s mountain-car block (the rl-zoo3 runs' and the
benchmark's), read by :func:`demo_settings`, so the demo and the robustness protocol run the same
agent.

1. the PPO expert on the mountain-car state twin (``experts/``; trained once, then reused),
2. about 1,000 steps of its episodes recorded from pixels as a Minari dataset (reused),
3. RAIF (all R-AIF parts on, and the auxiliary preference decoder, which renders CRSPP's states
   without changing what the agent learns) trained on ``sb3_raif/PixelMountainCar-v0`` from that
   seed data, with a per-episode CSV (reused when the saved model has finished its budget),
4. the ACR / R-S / SR table, the env step at which the 100-episode success rate first reached 0.9,
   the training minutes and the CPU and compute path they were measured on, a learning-curve PNG,
   and for one episode the trained agent plays a goal-image strip (observations above the agent's
   preferred images, CRSPP's states through the auxiliary decoder, the paper's Figure 3) and its
   open-loop prediction (real frames, the world model's frames after 5 context frames, their
   difference).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import OrderedDict
from pathlib import Path

PIXEL_ID = "sb3_raif/PixelMountainCar-v0"
STATE_ID = "sb3_raif/PixelMountainCar-State-v0"
DATASET_ID = "sb3_raif/mountain-car-expert-v0"
#: The budget within which every seed of the robustness protocol met a 100-episode success rate of
#: 0.9 on both compute paths (docs/notes/robustness.md: 13 of 13 runs; at 10,000 env steps 7 of 13).
#: docs/speed.md and the README say how long it takes.
DEFAULT_STEPS = 12_500
#: the keys of a raif.yml block that are RAIF constructor arguments
ZOO_ARGUMENTS = (
    "preset",
    "preset_kwargs",
    "batch_size",
    "sequence_length",
    "imagination_horizon",
    "buffer_size",
    "train_ratio",
    "learning_starts",
)


def demo_settings() -> tuple[dict, dict]:
    """RAIF arguments and ``policy_kwargs`` of ``raif.yml``'s block for pixel mountain car.

    ``policy_kwargs`` is written as rl-zoo3 writes it, a ``"dict(...)"`` string (or a mapping)."""
    from sb3_raif.hyperparams import hyperparams_block, hyperparams_file

    block = hyperparams_block(hyperparams_file("raif"), PIXEL_ID)
    arguments = {key: block[key] for key in ZOO_ARGUMENTS if key in block}
    text = block.get("policy_kwargs") or {}
    # the zoo's own notation: dict(...) of literals, evaluated with nothing else in reach
    policy_kwargs = eval(text, {"__builtins__": {}}, {"dict": dict}) if isinstance(text, str) else text
    return arguments, dict(policy_kwargs)


def _seed_data(steps: int, seed: int) -> str:
    """The PPO expert (trained once, then reused) and its seed dataset (recorded once, then reused)."""
    from sb3_raif.experts.seed_data import ensure_seed_data

    print(f"[1-2/4] seed data {DATASET_ID}: the PPO expert on {STATE_ID}, {steps} steps of it from pixels")
    return ensure_seed_data(PIXEL_ID, DATASET_ID, steps=steps, seed=seed)


def _train(out: Path, dataset: str, steps: int, preset: str | None, seed: int, actor_dist: str | None = None):
    import gymnasium as gym

    from sb3_raif import RAIF
    from sb3_raif.common.metrics_callback import EpisodeMetricsCallback

    arguments, policy_kwargs = demo_settings()
    if preset is not None:
        arguments["preset"] = preset
    preset = arguments.setdefault("preset", "tiny")
    # The auxiliary preference decoder renders the goal images; the agent learns as without it.
    policy_kwargs["preference_decoder"] = True
    if actor_dist is not None:
        arguments["preset_kwargs"] = {**arguments.get("preset_kwargs", {}), "actor_dist": actor_dist}
    settings = {**arguments, "policy_kwargs": policy_kwargs}
    model_path, state_path = out / "raif_mountain_car.zip", out / "raif_mountain_car.json"
    csv_path = out / "raif" / f"seed{seed}" / "episodes.csv"
    env = gym.make(PIXEL_ID)
    if model_path.exists() and state_path.exists():
        done = json.loads(state_path.read_text())
        # Reused only with the same settings: an older demo's JSON, which has none, trains anew.
        if done.get("steps") == steps and done.get("settings") == settings:
            print(f"[3/4] reusing the trained agent {model_path} ({steps} steps)")
            return RAIF.load(model_path, env=env), csv_path
    print(f"[3/4] training RAIF ({preset}) on {PIXEL_ID} for {steps} env steps from the seed data")
    if csv_path.exists():
        csv_path.unlink()  # a new run: the CSV must describe this run only
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    model = RAIF(
        "MultiCamPolicy",
        env,
        **arguments,
        expert_data=dataset,
        seed=seed,
        verbose=0,
        policy_kwargs=policy_kwargs,
    )
    start = time.time()
    model.learn(steps, callback=EpisodeMetricsCallback(csv_path, env_id=PIXEL_ID), progress_bar=True)
    model.save(model_path)
    state_path.write_text(
        json.dumps(
            {
                "steps": steps,
                "preset": preset,
                "settings": settings,
                "seed": seed,
                "actor_dist": actor_dist,
                "seconds": round(time.time() - start),
            }
        )
    )
    return model, csv_path


def _report(out: Path, csv_path: Path, model) -> None:
    from sb3_raif.common.metrics_callback import read_episodes_csv
    from sb3_raif.common.provenance import compute_path, cpu_label, machine
    from sb3_raif.report import format_table, plot_learning_curves, summarize
    from sb3_raif.zoo.report import first_step_reaching

    groups = OrderedDict([(f"R-AIF ({model.policy.preset.name})", [csv_path])])
    print("[4/4] results over the last 100 training episodes")
    print(format_table(summarize(groups)))
    episodes = read_episodes_csv(csv_path)
    first = first_step_reaching(episodes, 0.9, 100)
    steps = int(episodes["env_steps"][-1]) if len(episodes["env_steps"]) else 0
    reached = f"at env step {first:,.0f}" if first is not None else f"not within {steps:,} env steps"
    print(f"      100-episode success rate of 0.9 reached {reached}")
    state = out / "raif_mountain_car.json"
    seconds = json.loads(state.read_text()).get("seconds") if state.exists() else None
    if seconds is not None:
        info = machine()
        mkl = ", MKL's generic kernels" if info["mkl_fast_kernels"] is False else ""
        print(
            f"      training took {seconds / 60:.1f} minutes on {cpu_label(info)} "
            f"({compute_path(model)} path{mkl}; docs/speed.md)"
        )
    print(f"      learning curve: {plot_learning_curves(groups, out / 'learning_curve.png')}")


def pictures(model, out: Path, seed: int = 0) -> tuple[Path, Path]:
    """Figure 3 and the open-loop prediction for one episode the trained agent plays (its mode)."""
    import gymnasium as gym

    from sb3_raif.diagnostics.figures import open_loop_strip, preference_strip, record_episode, write_png

    env = gym.make(PIXEL_ID)
    try:
        episode = record_episode(model, env, deterministic=True, seed=seed)
    finally:
        env.close()
    goals = model.preferred_images(episode.observations)
    goal_png = write_png(preference_strip(episode.observations, goals), out / "goal_images.png")
    open_png = write_png(open_loop_strip(model, episode), out / "open_loop_prediction.png")
    return goal_png, open_png


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="demo_output", help="folder for the model, CSV and pictures")
    parser.add_argument("--steps", type=int, default=int(os.environ.get("DEMO_STEPS", DEFAULT_STEPS)))
    parser.add_argument("--seed-steps", type=int, default=1000, help="expert steps in the seed dataset")
    parser.add_argument("--preset", default=None, help="network sizes (default: raif.yml's, tiny)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--actor-dist",
        choices=("tanh_normal", "normal"),
        default=None,
        help="the actor distribution (default: the preset's, tanh_normal; normal: the authors' code's)",
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # Seed data lives next to the demo's other outputs unless the user keeps datasets elsewhere.
    os.environ.setdefault("MINARI_DATASETS_PATH", str((out / "datasets").resolve()))
    start = time.time()
    dataset = _seed_data(args.seed_steps, args.seed)
    model, csv_path = _train(out, dataset, args.steps, args.preset, args.seed, args.actor_dist)
    _report(out, csv_path, model)
    goal_png, open_png = pictures(model, out, args.seed)
    print(f"      goal images: {goal_png}; open-loop prediction: {open_png}")
    print(f"demo finished in {time.time() - start:.0f} s")


if __name__ == "__main__":
    main()
