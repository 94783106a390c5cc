"""Every R-AIF run on pixel mountain car, as it stood at 10,000 env steps, one row per setting.

Reads the committed rl-zoo3 logs under this folder (each setting's ``raif/<env>_<seed>/`` Monitor
CSV) and prints a Markdown table: per seed, the first env step at which the 100-episode success
rate reached 0.9 (or, where it did not by 10,000, the rate over the last 100 episodes that had
ended by then), and per setting how many of its runs met the goal. Run from anywhere::

    python docs/results/mountain_car/every_run.py > docs/results/mountain_car/every_run.md
"""

from __future__ import annotations

from pathlib import Path

from sb3_raif.common.metrics import success_rate
from sb3_raif.zoo.logs import find_runs, read_monitor_episodes
from sb3_raif.zoo.report import episodes_until, first_step_reaching

HERE = Path(__file__).resolve().parent
BUDGET = 10_000
ENV_ID = "sb3_raif/PixelMountainCar-v0"

#: (row label, log folders relative to this one); a seed found in two folders of one row is two runs.
SETTINGS: list[tuple[str, tuple[str, ...]]] = [
    ("default (raif.yml: the paper's and authors' settings)", ("logs", "rerun_seed1", "default_seed3")),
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


def table() -> str:
    rows: list[tuple[str, dict[int, list[str]], int, int]] = []
    for label, folders in SETTINGS:
        cells: dict[int, list[str]] = {}
        met = total = 0
        for name in folders:
            for run in sorted(_raif_runs(HERE / name), key=lambda r: r.seed):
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


if __name__ == "__main__":
    print(
        f"Every R-AIF run on {ENV_ID} at {BUDGET:,} env steps: the first env step with a 100-episode\n"
        "success rate of 0.9, or never (the rate over the last 100 episodes by then). Two runs of one\n"
        "seed in a cell are in the order of their folders. Made by `every_run.py` beside this file.\n"
    )
    print(table())
