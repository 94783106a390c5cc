"""Every R-AIF run on pixel mountain car, as it stood at 10,000 env steps, one row per setting.

Reads the committed rl-zoo3 logs under ``docs/results/mountain_car/`` (each setting's
``raif/<env>_<seed>/`` Monitor CSV) and prints a Markdown table: per seed, the first env step at
which the 100-episode success rate reached 0.9 (or, where it did not by 10,000, the rate over the
last 100 episodes that had ended by then), and per setting how many of its runs met the goal. The
notes page: ``docs/notes/plateau.md``. Run from anywhere::

    python experiments/mountain_car/every_run.py > docs/results/mountain_car/every_run.md
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_raif.common.metrics import success_rate
from sb3_raif.zoo.logs import find_runs, read_monitor_episodes
from sb3_raif.zoo.report import episodes_until, first_step_reaching

#: the committed logs, one folder per setting
RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results" / "mountain_car"
BUDGET = 10_000
ENV_ID = "sb3_raif/PixelMountainCar-v0"

#: (row label, log folders under :data:`RESULTS`); a seed found in two folders of one row is two runs.
#: Rows 3-4 change the protocol's setting (row 1: the authors' five choices as defaults) in two things,
#: 8-sequence batches and acting on the posterior's mode, and row 5 is row 3 with the five earlier
#: choices; each row after them overrides the earlier defaults (row 2).
SETTINGS: list[tuple[str, tuple[str, ...]]] = [
    ("the authors' 16 x 64 with their five choices (the protocol; raif.yml's before)", ("protocol",)),
    (
        "the earlier defaults (before the authors' five choices)",
        ("logs", "rerun_seed1", "default_seed3", "protocol_earlier"),
    ),
    (
        "raif.yml now: 8 sequences a batch (twice the updates, the same rows), "
        "acting on the posterior's mode",
        ("b8_mode",),
    ),
    ("the same on the float32 path (`precision='float32'`)", ("b8_mode_f32",)),
    ("raif.yml's setting with the five earlier choices", ("b8_mode_earlier",)),
    ("acting on the posterior's mode (`acting_latent='mode'`)", ("acting_mode",)),
    ("train ratio 128 (`train_ratio: 128`)", ("ratio128",)),
    ("train ratio 128, acting on the posterior's mode", ("ratio128_mode",)),
    ("world model and critic at 3e-4", ("fast_heads",)),
    ("actor at 3e-4", ("fast_actor",)),
    ("world model at 3e-4, squared-error critic at 1e-3", ("fast_mse",)),
    ("squared-error critic at 1e-3", ("critic_fit",)),
    ("entropy weight 3e-3", ("entropy_probe",)),
    ("success discount alpha 0.9", ("alpha_probe",)),
    ("actor std capped at 0.3", ("max_std",)),
    ("without CRSPP", ("ablations/no_crspp",)),
    ("without IG", ("ablations/no_ig",)),
    ("without the actor refresh", ("ablations/no_actor_refresh",)),
    ("without the positive buffer M+", ("ablations/no_positive_buffer",)),
]


def _cell(episodes: dict) -> tuple[str, bool]:
    """A run's cell at the budget and whether it met the goal (100-episode SR 0.9 by then)."""
    cut = episodes_until(episodes, BUDGET)
    first = first_step_reaching(cut, 0.9, 100)
    if first is not None:
        return f"{first:,.0f}", True
    return f"never ({success_rate(cut['success'], 100):.2f})", False


def _raif_runs(folder: Path) -> list:
    if not folder.is_dir():
        return []
    return [r for r in find_runs(folder) if r.algo == "raif" and r.env_id == ENV_ID]


def table(results: Path = RESULTS) -> str:
    """The Markdown table of every setting in :data:`SETTINGS` found under ``results``."""
    rows: list[tuple[str, dict[int, list[str]], int, int]] = []
    for label, folders in SETTINGS:
        cells: dict[int, list[str]] = {}
        met = total = 0
        for name in folders:
            for run in sorted(_raif_runs(results / name), key=lambda r: r.seed):
                text, ok = _cell(read_monitor_episodes(run.path))
                cells.setdefault(run.seed, []).append(text)
                met, total = met + ok, total + 1
        if total:
            rows.append((label, cells, met, total))
    seeds = sorted({seed for _, cells, _, _ in rows for seed in cells})  # a column for every seed run
    lines = [
        "| setting | " + " | ".join(f"seed {s}" for s in seeds) + " | runs meeting the goal |",
        "|---|" + "---|" * len(seeds) + "---|",
    ]
    for label, cells, met, total in rows:
        row = [" / ".join(cells.get(s, [])) for s in seeds]
        lines.append(f"| {label} | " + " | ".join(row) + f" | {met} of {total} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--results", type=Path, default=RESULTS, help="folder of the settings' logs")
    args = parser.parse_args(argv)
    print(
        f"Every R-AIF run on {ENV_ID} at {BUDGET:,} env steps: the first env step with a 100-episode\n"
        "success rate of 0.9, or never (the rate over the last 100 episodes by then). Two runs of one\n"
        "seed in a cell are in the order of their folders. Rows 3-4 change the protocol's setting (row 1)\n"
        "in two things, 8-sequence batches and acting on the posterior's mode, and row 5 is row 3 with\n"
        "the five earlier choices; each row after them overrides the earlier defaults (row 2). Made by\n"
        "`experiments/mountain_car/every_run.py`.\n"
    )
    print(table(args.results))


if __name__ == "__main__":
    main()
