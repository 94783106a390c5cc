"""The table of section 4 / Table 2 and learning curves from episode CSVs (``EpisodeMetricsCallback``):
runs grouped into named groups, ACR, R-S and SR per seed, mean +- std over the seeds."""

from __future__ import annotations

import json
import os
import re
from collections import OrderedDict
from pathlib import Path

import numpy as np

from sb3_raif.common.metrics import average_cumulative_reward, relative_stability, success_rate
from sb3_raif.common.metrics_callback import default_offset, read_episodes_csv
from sb3_raif.envs.suites import SUITES

__all__ = [
    "collect_runs",
    "format_table",
    "learning_curve",
    "plot_learning_curves",
    "seed_metrics",
    "summarize",
]

_SEED_SUFFIX = re.compile(r"[_-](seed|s|run)?[_-]?\d+$", re.IGNORECASE)  # not "-v0"
_SEED_NAME = re.compile(r"^(seed|s|run)?[_-]?\d+$", re.IGNORECASE)


def _is_episode_csv(path: Path) -> bool:
    try:
        with open(path) as f:
            header = f.readline().strip().split(",")
    except (OSError, UnicodeDecodeError):
        return False
    return {"return", "length", "success", "env_steps"} <= set(header)


def _group_name_of_csv(path: Path) -> str:
    folder = path.parent.resolve()
    if _SEED_NAME.match(folder.name) and folder.parent.name:
        return folder.parent.name
    stripped = _SEED_SUFFIX.sub("", folder.name)
    return stripped or folder.name


def collect_runs(inputs: list[str], labels: list[str] | None = None) -> OrderedDict[str, list[Path]]:
    """Map group name -> the episode CSVs (one per seed) of the inputs (see the module docstring)."""
    if labels and len(labels) not in (1, len(inputs)):
        raise ValueError(f"--label: give one label, or one per input ({len(inputs)}), not {len(labels)}")
    groups: OrderedDict[str, list[Path]] = OrderedDict()
    for i, item in enumerate(inputs):
        name = None
        if "=" in item and not os.path.exists(item):
            name, item = item.split("=", 1)
        path = Path(item)
        if not path.exists():
            raise FileNotFoundError(f"no such file or directory: {path}")
        if path.is_dir():
            csvs = sorted(p for p in path.rglob("*.csv") if _is_episode_csv(p))
            if not csvs:
                raise FileNotFoundError(
                    f"no episode CSV (columns return, length, success, env_steps) under {path}"
                )
            default = path.resolve().name
        else:
            if not _is_episode_csv(path):
                raise ValueError(
                    f"{path} is not an episode CSV (needs columns return, length, success, env_steps)"
                )
            csvs = [path]
            default = _group_name_of_csv(path)
        if labels:
            name = labels[0] if len(labels) == 1 else labels[i]
        groups.setdefault(name or default, []).extend(csvs)
    return groups


def _offset_for(csv: Path, offset: float | None) -> float:
    if offset is not None:
        return offset
    meta = csv.with_name(csv.stem + ".meta.json")
    if meta.exists():
        data = json.loads(meta.read_text())
        if data.get("offset") is not None:
            return float(data["offset"])
        suite_offset = default_offset(data.get("env_id"))
        if suite_offset is not None:
            return float(suite_offset)
    text = str(csv.resolve()).lower()
    for suite in SUITES.values():
        hints = {suite.key, suite.key.replace("_", ""), suite.key.replace("_", "-")}
        if suite.rs_offset is not None and any(hint in text for hint in hints):
            return suite.rs_offset
    raise ValueError(
        f"cannot tell the relative-stability offset of {csv}: no {meta.name} with an offset, no suite name "
        f"in its path; pass --offset"
    )


def seed_metrics(episodes: dict[str, np.ndarray], offset: float, window: int = 100) -> dict[str, float]:
    """ACR, R-S and SR of one seed's episodes over the last ``window`` episodes."""
    return {
        "acr": average_cumulative_reward(episodes["return"], window),
        "rs": relative_stability(episodes["return"], episodes["length"], offset, window),
        "sr": success_rate(episodes["success"], window),
        "episodes": len(episodes["return"]),
        "env_steps": int(episodes["env_steps"].max()) if len(episodes["env_steps"]) else 0,
    }


def summarize(
    groups: OrderedDict[str, list[Path]], window: int = 100, offset: float | None = None
) -> list[dict]:
    """One row per group: mean and std over seeds of ACR, R-S and SR, plus the per-seed values."""
    rows = []
    for name, csvs in groups.items():
        per_seed = [seed_metrics(read_episodes_csv(c), _offset_for(c, offset), window) for c in csvs]
        row: dict = {"group": name, "seeds": len(per_seed), "per_seed": per_seed}
        for key in ("acr", "rs", "sr"):
            values = np.array([s[key] for s in per_seed], dtype=np.float64)
            row[key] = float(np.mean(values))
            row[f"{key}_std"] = float(np.std(values))
        row["episodes"] = int(np.mean([s["episodes"] for s in per_seed]))
        row["env_steps"] = int(np.mean([s["env_steps"] for s in per_seed]))
        rows.append(row)
    return rows


def format_table(rows: list[dict], window: int = 100) -> str:
    """The table as Markdown: ACR, R-S and SR, mean +- std over seeds."""
    lines = [
        "| run | ACR | R-S | SR | seeds | episodes | env steps |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['group']} | {r['acr']:.2f} ± {r['acr_std']:.2f} | {r['rs']:.3f} ± {r['rs_std']:.3f} | "
            f"{r['sr']:.2f} ± {r['sr_std']:.2f} | {r['seeds']} | {r['episodes']} | {r['env_steps']} |"
        )
    lines.append("")
    lines.append(
        f"Over the last {window} episodes of each seed; mean ± std over seeds. R-S: lower is better."
    )
    return "\n".join(lines)


def learning_curve(episodes: dict[str, np.ndarray], smooth: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Env steps at each episode end and the trailing moving average of the return (``smooth`` episodes)."""
    returns = np.asarray(episodes["return"], dtype=np.float64)
    steps = np.asarray(episodes["env_steps"], dtype=np.float64)
    order = np.argsort(steps, kind="stable")
    returns, steps = returns[order], steps[order]
    csum = np.concatenate([[0.0], np.cumsum(returns)])
    idx = np.arange(1, len(returns) + 1)
    start = np.maximum(0, idx - smooth)
    return steps, (csum[idx] - csum[start]) / (idx - start)


def plot_learning_curves(
    groups: OrderedDict[str, list[Path]], path: str | os.PathLike, smooth: int = 100, points: int = 200
) -> Path:
    """Moving-average return vs env steps, one line per group (mean over seeds, band +- one std)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_raif.zoo.report import plot_band

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    for name, csvs in groups.items():
        plot_band(ax, [learning_curve(read_episodes_csv(c), smooth) for c in csvs], name, points)
    ax.set_xlabel("env steps")
    ax.set_ylabel(f"episode return ({smooth}-episode moving average)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
