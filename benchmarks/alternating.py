"""Update time of several RAIF settings, measured in one process, their updates taken in turn.

On a shared 2-core VM the speed drifts by 10-20 % between processes and minutes, more than the
difference between two settings that differ by one part. Here every setting is built in the same
process on the same replayed data, and their updates alternate (A, B, C, A, B, C, ...), so a drift
slows all of them alike; the medians and their ratios to the first setting are the measure.

Usage::

    python benchmarks/alternating.py "none: preference_decoder=False" \\
        "stride 1: preference_decoder=True preference_decoder_stride=1" \\
        "stride 4: preference_decoder=True preference_decoder_stride=4"
    python benchmarks/alternating.py "16 x 64: batch_size=16" "8 x 64: batch_size=8" --repeats 8

Each setting is ``"LABEL: KEY=VALUE ..."``; a key is a RAIF argument (``batch_size``,
``sequence_length``, ``precision``, ...), a preset field (``kl_dyn``, ...) or else a policy argument
(``preference_decoder``, ``acting_latent``, ...), each value a Python literal. The table gives
milliseconds per update and per 1,024 replayed rows (``B x T``), medians over the repeats, and each
as a ratio to the first setting; ``--json`` writes the per-update times too.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

from sb3_raif.hyperparams import key_values, split_arguments

ENV_ID = "sb3_raif/PixelMountainCar-v0"


def parse_setting(text: str) -> tuple[str, dict[str, Any]]:
    """``"LABEL: KEY=VALUE ..."`` to ``(label, {key: value})``, each value a Python literal."""
    label, sep, rest = text.partition(":")
    if not sep or not label.strip():
        raise ValueError(f"a setting is 'LABEL: KEY=VALUE ...', got {text!r}")
    values = key_values(rest.split(), f"setting {label.strip()!r}")
    return label.strip(), values


def build(values: dict[str, Any], preset: str, seed: int, fill: int):
    """A RAIF of one setting on pixel mountain car with ``fill`` random steps in its buffer."""
    import gymnasium as gym

    from sb3_raif import RAIF  # also registers the envs

    model = RAIF(
        "MultiCamPolicy",
        gym.make(ENV_ID),
        preset=preset,
        seed=seed,
        learning_starts=fill,
        buffer_size=2 * fill,
        **split_arguments(values),  # RAIF's own arguments, preset_kwargs and policy_kwargs
    )
    model.learn(fill)  # random actions only (the same seed gives every setting the same data)
    model.policy.set_training_mode(True)
    return model


def one_update(model) -> float:
    """Seconds of one full update: a batch, the world-model step, the behaviour step, the slow critic."""
    policy, buffer = model.policy, model.replay_buffer
    start = time.perf_counter()
    batch = buffer.sample(model.batch_size, model.sequence_length)
    starts, _ = policy.train_world_model(batch)
    policy.train_behavior(starts, batch)
    policy.update_slow()
    return time.perf_counter() - start


def measure(
    settings: list[tuple[str, dict[str, Any]]], preset: str, repeats: int, warmup: int, seed: int, fill: int
) -> list[dict[str, Any]]:
    """Per setting: label, ``B x T`` and the per-update seconds of the measured rounds."""
    models = [build(values, preset, seed, fill) for _, values in settings]
    times: list[list[float]] = [[] for _ in settings]
    for round_index in range(warmup + repeats):
        for i, model in enumerate(models):
            seconds = one_update(model)
            if round_index >= warmup:
                times[i].append(seconds)
    return [
        {"label": label, "batch": m.batch_size, "seq": m.sequence_length, "seconds": t}
        for (label, _), m, t in zip(settings, models, times)
    ]


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown: median ms per update and per 1,024 replayed rows, each also as a ratio to row 0."""
    lines = [
        "| setting | B x T | ms per update | x | ms per 1,024 rows | x |",
        "|---|---|---|---|---|---|",
    ]
    base_update = base_rows = None
    for row in rows:
        update = 1000.0 * statistics.median(row["seconds"])
        per_rows = update * 1024 / (row["batch"] * row["seq"])
        base_update = base_update or update
        base_rows = base_rows or per_rows
        lines.append(
            f"| {row['label']} | {row['batch']} x {row['seq']} | {update:,.0f} | {update / base_update:.2f} "
            f"| {per_rows:,.0f} | {per_rows / base_rows:.2f} |"
        )
    return "\n".join(lines)


def settings_parser(description: str, json_help: str) -> argparse.ArgumentParser:
    """The arguments of a benchmark of settings: the settings, ``--preset``, ``--seed`` and ``--json``."""
    parser = argparse.ArgumentParser(
        description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("settings", nargs="+", help="'LABEL: KEY=VALUE ...' (at least one)")
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help=json_help)
    return parser


def parsed_settings(
    parser: argparse.ArgumentParser, args: argparse.Namespace
) -> list[tuple[str, dict[str, Any]]]:
    """``args.settings`` parsed, or the parser's usage error naming the bad one."""
    try:
        return [parse_setting(text) for text in args.settings]
    except ValueError as err:
        parser.error(str(err))


def print_header(preset: str) -> None:
    import torch as th

    from sb3_raif.common.mkl_vendor import describe_mkl

    threads = th.get_num_threads()
    print(f"torch {th.__version__}, {threads} threads, {describe_mkl()}, preset {preset}, env {ENV_ID}")


def write_json(result: Any, path: str | None) -> None:
    """A benchmark's result with its raw times, where ``--json`` asked for it."""
    if path:
        with open(path, "w", encoding="utf-8") as f:
            json.dump(result, f, indent=2)


def main(argv: list[str] | None = None) -> None:
    parser = settings_parser(__doc__, "also write the per-update times to this file")
    parser.add_argument("--repeats", type=int, default=6, help="measured updates per setting")
    parser.add_argument("--warmup", type=int, default=2, help="updates per setting before measuring")
    parser.add_argument("--fill", type=int, default=1024, help="random env steps in each buffer first")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.warmup < 0:
        parser.error("--repeats must be >= 1 and --warmup >= 0")
    settings = parsed_settings(parser, args)
    print_header(args.preset)
    rows = measure(settings, args.preset, args.repeats, args.warmup, args.seed, args.fill)
    print(table(rows))
    write_json(rows, args.json)


if __name__ == "__main__":
    main()
