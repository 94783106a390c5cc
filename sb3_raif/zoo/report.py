"""The paper-style report of rl-zoo3 runs: Table 2, ``summary.json`` and learning curves.

:func:`write_report` reads one or more rl-zoo3 log folders (``python -m sb3_raif.benchmark`` writes
one; any rl-zoo3 ``-f`` folder works) and writes into ``out``:

* ``table.md``: Table 2's layout, per env a row per agent: ACR, R-S and SR over the last ``window``
  (100) training episodes of each seed as mean +- std over seeds (population std), the best of each
  column in bold, with the paper's Table 2 rows and budget beside ours where it has the env;
* ``summary.json``: env id -> agent (the algo) -> ``acr_mean``, ``acr_std``, ``rs_mean``, ``rs_std``,
  ``sr_mean``, ``sr_std``, ``env_steps``, ``seeds``, ``first_step_sr_0.9`` (mean over seeds of the
  env step at which the 100-episode success rate first reached 0.9; null if no seed got there),
  ``sr_0.9_seeds`` (how many did), ``wall_time_s`` (mean training time of a seed, from the
  benchmark's ``done.json``; null where a seed has none) and ``per_seed`` (each seed's numbers);
* runs that have not reached their budget (no final model: a sweep in progress) are left out, and
  named under the table, unless ``include_unfinished``;
* ``curves_<env name>.png``: success rate and return (100-episode moving averages) against env steps,
  mean over seeds with a band of +- one std, the expert's level dashed where it is known.

Runs on a state twin (``...-State-v0``: the experts' upper bound) are reported with their pixel env,
as agent ``<algo>-state`` (shown as ``PPO (state)``). Ablations (a run whose ``config.yml`` turns a
part off, e.g. ``-params "raif.use_crspp:False"``) are agents of their own, ``raif-no-crspp`` (shown as
``R-AIF without CRSPP``); their runs usually live in folders of their own, reported together with
the full agent's by giving every folder.
"""

from __future__ import annotations

import json
import warnings
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from sb3_raif.common.metrics import average_cumulative_reward, relative_stability, success_rate
from sb3_raif.common.metrics_callback import default_offset
from sb3_raif.zoo.logs import ZooRun, find_runs, read_monitor_episodes

__all__ = [
    "DISPLAY",
    "agent_name",
    "episodes_until",
    "first_step_reaching",
    "load_paper_table",
    "plot_band",
    "summarize_runs",
    "write_report",
]

#: How an algorithm is named in the tables.
DISPLAY = {
    "raif": "R-AIF",
    "dreamer": "DreamerV3-style",
    "daivpg": "DAIVPG-G",
    "himst": "Himst-G",
    "ppo": "PPO",
    "sac": "SAC",
}
#: How a part an ablation turned off (``use_<part>: False``) is named in the tables.
PARTS = {
    "crspp": "CRSPP",
    "ig": "IG",
    "actor_refresh": "actor refresh",
    "positive_buffer": "positive buffer M+",
}
_WITHOUT = "-no-"


def load_paper_table() -> dict[str, Any]:
    """The paper's Table 2 (``sb3_raif/data/paper_table2.json``)."""
    text = resources.files("sb3_raif").joinpath("data/paper_table2.json").read_text()
    return json.loads(text)


def _pixel_id(env_id: str) -> str:
    return env_id.replace("-State-v", "-v") if env_id.startswith("sb3_raif/") else env_id


def agent_name(run: ZooRun) -> str:
    """The summary key of a run's agent: the algorithm, ``-no-<part>`` per part an ablation turned
    off, ``-state`` on a state twin."""
    agent = run.algo + "".join(f"{_WITHOUT}{part}" for part in run.ablated)
    return f"{agent}-state" if run.env_id.endswith("-State-v0") else agent


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.0f}" if seconds >= 60 else f"{seconds / 60:.1f}"


def _is_state(agent: str) -> bool:
    return agent.endswith("-state")


def _display(agent: str) -> str:
    algo, *ablated = agent.removesuffix("-state").split(_WITHOUT)
    name = DISPLAY.get(algo, algo)
    if ablated:
        name += " without " + ", ".join(PARTS.get(part, part) for part in ablated)
    return f"{name} (state)" if _is_state(agent) else name


def first_step_reaching(
    episodes: dict[str, np.ndarray], threshold: float = 0.9, window: int = 100
) -> float | None:
    """The env step at which the success rate over the last ``window`` episodes first reached
    ``threshold`` (counted from the ``window``-th episode on), or None if it never did."""
    success = np.asarray(episodes["success"], dtype=np.float64)
    if len(success) < window:
        return None
    rolling = np.convolve(success, np.ones(window), mode="valid") / window  # episodes window-1 ..
    hit = np.flatnonzero(rolling >= threshold - 1e-12)
    return float(episodes["env_steps"][hit[0] + window - 1]) if len(hit) else None


def _seed_metrics(run: ZooRun, episodes: dict[str, np.ndarray], window: int) -> dict[str, Any]:
    offset = default_offset(run.env_id)
    return {
        "seed": run.seed,
        "acr": average_cumulative_reward(episodes["return"], window),
        "rs": relative_stability(episodes["return"], episodes["length"], offset, window)
        if offset is not None
        else float("nan"),
        "sr": success_rate(episodes["success"], window),
        "episodes": len(episodes["return"]),
        "env_steps": int(episodes["env_steps"][-1]) if len(episodes["env_steps"]) else 0,
        "first_step_sr_0.9": first_step_reaching(episodes, 0.9, window),
        "wall_time_s": run.wall_time_s,
    }


def episodes_until(episodes: dict[str, np.ndarray], until_step: int | None) -> dict[str, np.ndarray]:
    """The episodes that ended by ``until_step`` env steps (all when it is None): a run as it stood
    at that budget, for runs that went on past it."""
    if until_step is None:
        return episodes
    keep = episodes["env_steps"] <= until_step
    return {key: value[keep] for key, value in episodes.items()}


def _episodes(run: ZooRun, until_step: int | None) -> dict[str, np.ndarray]:
    """The run's episodes, only those that ended by ``until_step`` env steps when it is given."""
    return episodes_until(read_monitor_episodes(run.path), until_step)


def summarize_runs(
    runs: list[ZooRun], window: int = 100, until_step: int | None = None
) -> OrderedDict[str, OrderedDict[str, dict]]:
    """pixel env id -> agent (algo, ``<algo>-state``) -> the summary of its seeds (module docstring).

    :param until_step: count only the episodes that ended by this many env steps (an equal budget
        for runs of different lengths; the wall time only of runs that had ended by then); ``None``: all
    """
    groups: OrderedDict[str, OrderedDict[str, list[dict]]] = OrderedDict()
    for run in runs:
        everything = read_monitor_episodes(run.path)
        episodes = episodes_until(everything, until_step)
        if not len(episodes["return"]):
            continue
        metrics = _seed_metrics(run, episodes, window)
        if len(episodes["return"]) < len(everything["return"]):
            metrics["wall_time_s"] = None  # the run went on past the cut: its time is of more steps
        by_agent = groups.setdefault(_pixel_id(run.env_id), OrderedDict())
        by_agent.setdefault(agent_name(run), []).append(metrics)
    summary: OrderedDict[str, OrderedDict[str, dict]] = OrderedDict()
    for env_id, agents in groups.items():
        summary[env_id] = OrderedDict()
        for label, seeds in agents.items():
            row: dict[str, Any] = {}
            for key in ("acr", "rs", "sr"):
                values = np.array([s[key] for s in seeds], dtype=np.float64)
                row[f"{key}_mean"], row[f"{key}_std"] = float(np.mean(values)), float(np.std(values))
            reached = [s["first_step_sr_0.9"] for s in seeds if s["first_step_sr_0.9"] is not None]
            row["env_steps"] = int(np.mean([s["env_steps"] for s in seeds]))
            row["seeds"] = len(seeds)
            row["first_step_sr_0.9"] = float(np.mean(reached)) if reached else None
            row["sr_0.9_seeds"] = len(reached)
            times = [s["wall_time_s"] for s in seeds if s["wall_time_s"] is not None]
            row["wall_time_s"] = float(np.mean(times)) if len(times) == len(seeds) else None
            row["per_seed"] = seeds
            summary[env_id][label] = row
    return summary


def _cell(mean: float, std: float, digits: int, best: bool) -> str:
    if not np.isfinite(mean):
        return "n/a"
    text = f"{mean:.{digits}f} ± {std:.{digits}f}"
    return f"**{text}**" if best else text


def _best(rows: Mapping[str, dict], key: str, lower: bool) -> float:
    values = [r[f"{key}_mean"] for r in rows.values() if np.isfinite(r[f"{key}_mean"])]
    if not values:
        return float("nan")
    return min(values) if lower else max(values)


def format_table2(summary: Mapping[str, Mapping[str, dict]], paper: dict[str, Any], window: int = 100) -> str:
    """Table 2's layout as Markdown, ours and (in italics) the paper's rows."""
    from sb3_raif.envs.suites import suite_of

    lines = []
    for env_id, rows in summary.items():
        suite = suite_of(env_id)
        task = paper["results"].get(env_id, {}).get("task")
        lines += [f"### {task} (`{env_id}`)" if task else f"### `{env_id}`", ""]
        lines += [
            "| agent | ACR | R-S | SR | env steps | seeds | first step SR >= 0.9 | minutes per seed |",
            "|---|---|---|---|---|---|---|---|",
        ]
        # State-twin runs are the upper bound (privileged state, the twin's shaped reward): not
        # candidates for the best cell, and their ACR / R-S are of another reward than the pixel rows'.
        pixel_rows = {agent: r for agent, r in rows.items() if not _is_state(agent)}
        # R-S is 0 for returns that never change, an agent that never succeeds included, so it is
        # compared among the agents with the highest success rate (the paper's use: stability of
        # the agents that solve the task).
        best_sr = _best(pixel_rows, "sr", False)
        top = {agent: r for agent, r in pixel_rows.items() if r["sr_mean"] == best_sr and best_sr > 0}
        best = {"acr": _best(pixel_rows, "acr", False), "rs": _best(top, "rs", True), "sr": best_sr}
        # the pixel agents first, the upper bound under them
        for agent, r in sorted(rows.items(), key=lambda item: _is_state(item[0])):
            first = r["first_step_sr_0.9"]
            reached = (
                f"{first:,.0f} ({r['sr_0.9_seeds']}/{r['seeds']} seeds)" if first is not None else "never"
            )
            pixels = not _is_state(agent)
            acr = _cell(r["acr_mean"], r["acr_std"], 1, pixels and r["acr_mean"] == best["acr"])
            rs = _cell(r["rs_mean"], r["rs_std"], 2, pixels and r["rs_mean"] == best["rs"])
            sr = _cell(r["sr_mean"], r["sr_std"], 2, pixels and r["sr_mean"] == best["sr"])
            if not pixels:
                acr, rs = f"({acr})", f"({rs})"
            minutes = "" if r.get("wall_time_s") is None else _minutes(r["wall_time_s"])
            lines.append(
                f"| {_display(agent)} | {acr} | {rs} | {sr} | {r['env_steps']:,} | {r['seeds']} | {reached} "
                f"| {minutes} |"
            )
        published = paper["results"].get(env_id)
        if published is not None:
            budget = paper["env_steps"].get(env_id) or (suite.paper_steps if suite else None)
            for key, name in paper["agents"].items():
                if key in published:
                    p = published[key]
                    cells = " | ".join(f"*{p[k][0]} ± {p[k][1]}*" for k in ("acr", "rs", "sr"))
                    lines.append(f"| *{name} (paper)* | {cells} | *{budget:,}* | *{paper['seeds']}* | | |")
        short = [
            f"{_display(agent)} {min(seed['episodes'] for seed in r['per_seed'])}"
            for agent, r in rows.items()
            if r.get("per_seed") and min(seed["episodes"] for seed in r["per_seed"]) < window
        ]
        if short:  # long episodes (Meta-World: 160 steps) at a small budget
            lines += [
                "",
                f"Fewer than {window} episodes (the metrics are over all of them): {', '.join(short)}.",
            ]
        lines.append("")
    lines.append(
        f"Over the last {window} training episodes of each seed; mean ± std over seeds (population std). "
        "Best of our rows in bold (R-S among the rows of the highest SR: returns that never change "
        "have an R-S of 0); R-S: lower is better. Minutes: training wall time of a seed (the "
        "benchmark's done.json; resumes added up). Paper rows: Table 2 of the R-AIF paper."
    )
    if any(_is_state(agent) for rows in summary.values() for agent in rows):
        lines.append(
            "\n(state) rows: trained on the state twin, the upper bound; their ACR and R-S, in "
            "parentheses, are of the twin's shaped reward and not comparable with the pixel rows' "
            "(their SR is)."
        )
    return "\n".join(lines)


def _moving(values: np.ndarray, window: int) -> np.ndarray:
    csum = np.concatenate([[0.0], np.cumsum(values, dtype=np.float64)])
    idx = np.arange(1, len(values) + 1)
    start = np.maximum(0, idx - window)
    return (csum[idx] - csum[start]) / (idx - start)


def plot_band(ax, curves: list[tuple[np.ndarray, np.ndarray]], label: str, points: int = 200) -> None:
    """One line per agent on ``ax``: the mean over its seeds' ``(x, y)`` curves, a +- one std band."""
    curves = [(x, y) for x, y in curves if len(x)]
    if not curves:
        return
    begin, end = min(x[0] for x, _ in curves), max(x[-1] for x, _ in curves)
    grid = np.linspace(begin, end, points) if end > begin else np.array([end])
    # After its last episode a seed's moving average stays where it ended (np.interp holds y[-1]);
    # dropping the seed there instead would turn the mean into that of the other seeds alone.
    ys = np.array([np.where(grid >= x[0], np.interp(grid, x, y), np.nan) for x, y in curves])
    with warnings.catch_warnings():  # grid points no seed covers
        warnings.simplefilter("ignore", category=RuntimeWarning)
        mean, std = np.nanmean(ys, axis=0), np.nanstd(ys, axis=0)
    line = ax.plot(grid, mean, label=f"{label} ({len(curves)} seed{'s' if len(curves) > 1 else ''})")[0]
    if len(curves) > 1:
        ax.fill_between(grid, mean - std, mean + std, color=line.get_color(), alpha=0.2, linewidth=0)


def expert_level(env_id: str) -> float | None:
    """The mean return of the env's seed-data expert, where its dataset is in local storage."""
    try:
        from sb3_raif.common.datasets import open_dataset
        from sb3_raif.envs.suites import dataset_id

        meta = open_dataset(dataset_id(env_id)).storage.metadata.get("sb3_raif", {})
    except Exception:  # no dataset, or Minari not installed: no expert line
        return None
    value = meta.get("mean_return")
    return float(value) if value is not None else None


def plot_env(
    runs: list[ZooRun],
    path: Path,
    window: int = 100,
    expert: float | None = None,
    until_step: int | None = None,
) -> Path:
    """Success rate and return against env steps for one env, a line per agent (state-twin runs,
    whose return is of the twin's shaped reward, in the success-rate panel only)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_sr, ax_ret) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=110)
    by_agent: OrderedDict[str, list[dict[str, np.ndarray]]] = OrderedDict()
    for run in runs:
        episodes = _episodes(run, until_step)
        if len(episodes["return"]):
            by_agent.setdefault(agent_name(run), []).append(episodes)
    for agent, seeds in sorted(by_agent.items(), key=lambda item: _is_state(item[0])):
        label = _display(agent)
        success = [(e["env_steps"], _moving(e["success"].astype(float), window)) for e in seeds]
        plot_band(ax_sr, success, label)
        if not _is_state(agent):  # a state twin's return is of its shaped reward: another scale
            plot_band(ax_ret, [(e["env_steps"], _moving(e["return"], window)) for e in seeds], label)
    if expert is not None:
        ax_ret.axhline(expert, color="tab:pink", linestyle="--", label="expert (seed data)")
    ax_sr.set_ylabel(f"success rate ({window}-episode moving average)")
    ax_ret.set_ylabel(f"return ({window}-episode moving average)")
    for ax in (ax_sr, ax_ret):
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    ax_sr.set_ylim(-0.05, 1.05)
    fig.suptitle(_pixel_id(runs[0].env_id))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _runs_of(log_folders: Sequence[str | Path]) -> list[ZooRun]:
    """The runs of every folder; one run (agent, env, seed) found twice is an error."""
    runs: list[ZooRun] = []
    seen: dict[tuple[str, str, int], Path] = {}
    for folder in log_folders:
        for run in find_runs(folder):
            key = (agent_name(run), run.env_id, run.seed)
            if key in seen:
                raise ValueError(
                    f"{_display(key[0])} on {run.env_id} seed {run.seed} is in two folders: {seen[key]} and "
                    f"{run.path}; give each run once"
                )
            seen[key] = run.path
            runs.append(run)
    return sorted(runs, key=lambda r: (r.algo, len(r.ablated), r.ablated, r.env_id, r.seed))


def write_report(
    log_folder: str | Path | Sequence[str | Path],
    out: str | Path,
    window: int = 100,
    include_unfinished: bool = False,
    until_step: int | None = None,
    agents: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Write ``table.md``, ``summary.json`` and one ``curves_<env>.png`` per env into ``out``.

    :param log_folder: an rl-zoo3 log folder, or several (e.g. the full agent's and its ablations')
    :param until_step: report every run as it stood at this many env steps (its episodes that had
        ended by then), e.g. to compare runs of different budgets at an equal one
    :param include_unfinished: also report runs that have not reached their budget (no final
        model yet: a sweep in progress); by default they are left out and ``table.md`` names them
    :param agents: report only these agents (the summary's keys: ``raif``, ``raif-no-ig``,
        ``ppo-state``, ...); ``None``: all
    :raises FileNotFoundError: no rl-zoo3 run with Monitor logs under ``log_folder``
    :raises ValueError: the same run (agent, env, seed) in two of the folders; an agent of
        ``agents`` with no run there; no episode ended by ``until_step``
    :return: the summary (as written to ``summary.json``)
    """
    folders = [log_folder] if isinstance(log_folder, (str, Path)) else list(log_folder)
    runs = _runs_of(folders)
    log_folder = ", ".join(str(folder) for folder in folders)
    if not runs:
        raise FileNotFoundError(
            f"no rl-zoo3 run under {log_folder} (expected <algo>/<env>_<n>/ folders with Monitor CSVs)"
        )
    if agents is not None:
        present = sorted({agent_name(run) for run in runs})
        missing = [agent for agent in agents if agent not in present]
        if missing:
            raise ValueError(
                f"no run of {', '.join(missing)} under {log_folder}; its agents: {', '.join(present)}"
            )
        runs = [run for run in runs if agent_name(run) in agents]
    unfinished = [] if include_unfinished else [run for run in runs if not run.finished]
    runs = [run for run in runs if run not in unfinished]
    if not runs:
        raise FileNotFoundError(
            f"no finished run under {log_folder} ({len(unfinished)} still running or interrupted; "
            "include_unfinished=True / --include-unfinished reports them)"
        )
    if until_step is not None and until_step < 1:
        raise ValueError(f"until_step must be a positive number of env steps, got {until_step}")
    summary = summarize_runs(runs, window, until_step)
    if not summary:
        raise ValueError(
            f"no episode of any run under {log_folder} had ended by env step {until_step:,}: nothing to "
            "report (a later --until-step, or none)"
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = format_table2(summary, load_paper_table(), window)
    if until_step is not None:
        table += (
            f"\n\nEvery run as it stood at {until_step:,} env steps (the episodes that had ended by then)."
        )
    if unfinished:
        names = ", ".join(f"{_display(agent_name(run))} {run.env_id} seed {run.seed}" for run in unfinished)
        table += f"\n\nLeft out, not finished: {names}."
    (out / "table.md").write_text(table + "\n")
    compact = {env: {label: dict(row) for label, row in rows.items()} for env, rows in summary.items()}
    (out / "summary.json").write_text(json.dumps(compact, indent=1) + "\n")
    envs: OrderedDict[str, list[ZooRun]] = OrderedDict()
    for run in runs:
        envs.setdefault(_pixel_id(run.env_id), []).append(run)
    for env_id, env_runs in envs.items():
        name = env_id.split("/", 1)[-1]
        plot_env(env_runs, out / f"curves_{name}.png", window, expert_level(env_id), until_step)
    return compact
