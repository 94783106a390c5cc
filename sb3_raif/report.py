"""The paper's table and learning curves (``python -m sb3_raif.report``).

Given rl-zoo3 log folders (``python -m sb3_raif.benchmark --out DIR`` or any rl-zoo3 ``-f``
folder: one, or several reported together, e.g. the full agent's and its ablations'), it writes the
paper-style report of :mod:`sb3_raif.zoo.report`: ``table.md`` in Table 2's layout beside the
paper's numbers, ``summary.json`` and ``curves_<env>.png``::

    python -m sb3_raif.report results/mc --out docs/results
    python -m sb3_raif.report results/mc results/ablation_no_ig --until-step 10000 --out docs/ablations

Otherwise it reads the CSVs that :class:`~sb3_raif.common.metrics_callback.EpisodeMetricsCallback`
writes (columns ``episode, return, length, success, env_steps, env_index, wall_time``), one CSV per
seed, grouped into runs (an algorithm on an env), and

* prints the table of section 4 / Table 2: ACR, R-S and SR over the last ``window`` (100) episodes of
  each seed, as mean +- std over the seeds (population std; 0 for one seed), and writes it to
  ``<out>/table.md`` and ``<out>/table.csv``;
* writes ``<out>/learning_curves.png``: the moving average (``--smooth`` episodes) of the return
  against env steps, one line per group, the mean over seeds with a band of +- one std.

Grouping: ``--label`` names the groups (once: every input is one group; once per input: one group each);
``NAME=PATH`` names one input; otherwise a directory input is one group named after it (every
``*.csv`` episode file under it is one seed), and a CSV file input belongs to the group named after
its folder, with a trailing seed part (``seed0``, ``_1``, ``-s2``, ...) dropped, or after the folder
above when the folder is only a seed name.

R-S needs the per-step reward offset: ``--offset``, else the ``offset`` of the CSV's ``.meta.json``
(written by the callback), else the suite's default from the names in the path.

Example::

    python -m sb3_raif.report logs/raif_mc logs/dreamer_mc --out reports/mc

``python -m sb3_raif.report preferences MODEL ENV --out FILE.png`` draws the paper's Figure 3 for a
saved RAIF: the model plays one episode of ``ENV`` and the PNG shows evenly spaced observations
(top) over CRSPP's goal images for them (a row per ``--mode``), per camera
(:mod:`sb3_raif.diagnostics.figures`); it also prints how close CRSPP's posterior is to the world model's
(:func:`sb3_raif.raif.visualization.preference_alignment`).

``python -m sb3_raif.report objective MODEL ENV --buffer PKL`` prints how much each term of G (reward,
CRSPP similarity, -IG) varies over imagined rollouts of the model's replay buffer, beside the return
scale its advantages are divided by, and how close the reward head, the continue head and the critic
are to their targets (:mod:`sb3_raif.diagnostics.objective_terms`).

``python -m sb3_raif.report robustness DIR ... --budget 10000 --goal 0.9`` prints the robustness
protocol of rl-zoo3 runs: per agent, env and compute path, the fraction of seeds whose
100-episode success rate reached the goal within the budget, the median first step and its
range (:mod:`sb3_raif.zoo.robustness`).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import sys
from collections import OrderedDict
from pathlib import Path

import numpy as np

from sb3_raif.common.metrics import average_cumulative_reward, relative_stability, success_rate
from sb3_raif.common.metrics_callback import default_offset, read_episodes_csv
from sb3_raif.envs.suites import SUITES

__all__ = ["collect_runs", "learning_curve", "main", "plot_learning_curves", "seed_metrics", "summarize"]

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


def _is_zoo_folder(path: Path) -> bool:
    """An rl-zoo3 log folder: ``<algo>/<env>_<n>/`` folders with Monitor CSVs."""
    return path.is_dir() and any(path.glob("*/*_*/*monitor.csv"))


def _make_env(env_id: str):
    """``gym.make(env_id)``, or None after printing why it cannot be made."""
    import gymnasium as gym

    try:
        return gym.make(env_id)
    except gym.error.Error as error:
        print(f"error: cannot make env {env_id!r}: {error}", file=sys.stderr)
        return None


def preferences_main(argv: list[str]) -> int:
    """``python -m sb3_raif.report preferences MODEL ENV --out FILE.png``."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_raif.report preferences",
        description="The paper's Figure 3 for a saved model: observations of one episode over the "
        "goal images CRSPP decodes for them.",
    )
    parser.add_argument(
        "model", help="a saved RAIF .zip (model.save, the zoo's best_model.zip, a checkpoint)"
    )
    parser.add_argument(
        "env", help="gymnasium env id with the model's observation space, e.g. sb3_raif/PixelMountainCar-v0"
    )
    parser.add_argument("--out", default="preferences.png", help="output PNG (preferences.png)")
    parser.add_argument(
        "--mode", nargs="+", choices=("posterior", "ahead", "open_loop"), default=["posterior"],
        help="one goal row per mode: posterior (a goal per observation), ahead (the preference "
        "rollout --horizon steps ahead of each observation), open_loop (5 context steps, then the "
        "preference rollout)",
    )  # fmt: skip
    parser.add_argument(
        "--horizon", type=int, default=None, help="rollout steps of --mode ahead (the model's horizon)"
    )
    parser.add_argument(
        "--decoder", choices=("auto", "preference", "world_model"), default="auto",
        help="what renders the goals: the auxiliary preference decoder (preference; a model trained "
        "with policy_kwargs=dict(preference_decoder=True)), the world model's decoder (world_model), "
        "or the first where the model has it (auto)",
    )  # fmt: skip
    parser.add_argument("--frames", type=int, default=10, help="columns: evenly spaced time steps (10)")
    parser.add_argument("--scale", type=int, default=2, help="pixel upscaling factor (2)")
    parser.add_argument("--max-steps", type=int, default=None, help="cut the episode after this many steps")
    parser.add_argument("--seed", type=int, default=0, help="env reset seed (0)")
    parser.add_argument(
        "--stochastic", action="store_true", help="sample actions instead of the actor's mode"
    )
    parser.add_argument("--device", default="auto", help="torch device (auto)")
    parser.add_argument(
        "--fit-crspp", type=int, default=0, metavar="UPDATES",
        help="diagnosis: first train CRSPP alone on the model's seed data for UPDATES steps (the "
        "saved model is not changed; sb3_raif.diagnostics.preference_fit)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    import sb3_raif
    from sb3_raif.diagnostics.figures import preference_alignment, preference_figure

    env = _make_env(args.env)
    if env is None:
        return 2
    try:
        model = sb3_raif.RAIF.load(args.model, env=env, device=args.device)
        if args.fit_crspp:
            from sb3_raif.diagnostics.preference_fit import fit_preferences

            fit_preferences(model, args.fit_crspp, log_every=max(args.fit_crspp // 4, 1))
        path, episode = preference_figure(
            model, env, args.out, args.mode, args.frames, args.scale,
            deterministic=not args.stochastic, max_steps=args.max_steps, seed=args.seed,
            horizon=args.horizon, decoder=args.decoder,
        )  # fmt: skip
        alignment = preference_alignment(model, episode)
    except (ValueError, FileNotFoundError, KeyError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    finally:
        env.close()
    outcome = "succeeded" if episode.success else "did not succeed"
    rows = ", ".join(["observations", *args.mode])
    print(f"wrote {path} (rows: {rows}; episode of {len(episode.actions)} steps {outcome})")
    print(
        "CRSPP posterior vs the world model's, mean over the episode: "
        + ", ".join(f"{key} {value:.4g}" for key, value in alignment.items())
    )
    return 0


def _corr_cell(corr: float) -> str:
    return f"{corr:+.3f}" if np.isfinite(corr) else "none (constant)"


def format_objective_terms(stats: dict[str, dict[str, float]]) -> str:
    """A Markdown table of :func:`~sb3_raif.diagnostics.objective_terms.objective_terms`' statistics."""
    lines = [
        "| term of G | mean per step | std per step | std of its sum over H | of the return scale S "
        "| corr with G |",
        "|---|---|---|---|---|---|",
    ]
    for name, row in stats.items():
        lines.append(
            f"| {name} | {row['mean']:+.4f} | {row['std']:.4f} | {row['horizon_std']:.4f} "
            f"| {row['of_scale']:.3f} | {_corr_cell(row['corr'])} |"
        )
    return (
        "\n".join(lines)
        + f"\n\nS (the return scale the advantages are divided by): {stats['G']['scale']:.4f}"
    )


def format_head_fit(fit: dict[str, dict[str, float]]) -> str:
    """A Markdown table of :func:`~sb3_raif.diagnostics.objective_terms.head_fit`'s statistics."""
    what = {
        "reward": "reward head on replayed rows vs their rewards",
        "continue": "continue head on replayed rows vs their continue flags",
        "critic": "critic v(s_t) on imagined steps vs their lambda-returns",
    }
    lines = [
        "| head | prediction mean (std) | target mean (std) | RMSE | corr |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {what.get(name, name)} | {row['pred_mean']:+.4f} ({row['pred_std']:.4f}) "
        f"| {row['target_mean']:+.4f} ({row['target_std']:.4f}) | {row['rmse']:.4f} "
        f"| {_corr_cell(row['corr'])} |"
        for name, row in fit.items()
    ]
    cont = fit["continue"]
    if cont["terminal_rows"] > 0:
        tail = (
            f"{int(cont['terminal_rows'])} replayed rows end an episode; the continue head gives them "
            f"{cont['pred_at_terminal']:.3f} on average (1 = continues)."
        )
    else:
        tail = "No replayed row ends an episode."
    return "\n".join(lines) + "\n\n" + tail


def objective_main(argv: list[str]) -> int:
    """``python -m sb3_raif.report objective MODEL ENV --buffer PKL``."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_raif.report objective",
        description="Each term of G (reward, CRSPP similarity, -IG; eq. 7) over imagined rollouts of "
        "a saved agent's replay buffer, beside the return scale its advantages are divided by, and "
        "how close the reward head, continue head and critic are to their targets.",
    )
    parser.add_argument("model", help="a saved RAIF or Dreamer .zip")
    parser.add_argument("env", help="gymnasium env id with the model's observation space")
    parser.add_argument(
        "--buffer", required=True,
        help="its replay buffer (save_replay_buffer; the benchmark's "
        "rl_model_replay_buffer_<steps>_steps.pkl)",
    )  # fmt: skip
    parser.add_argument("--batches", type=int, default=8, help="replayed B x T batches (8)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the batch sampling and rollouts (0)")
    parser.add_argument("--device", default="auto", help="torch device (auto)")
    args = parser.parse_args(argv)
    import sb3_raif
    from sb3_raif.diagnostics.objective_terms import replay_diagnostics

    env = _make_env(args.env)
    if env is None:
        return 2
    try:
        model = sb3_raif.RAIF.load(args.model, env=env, device=args.device)
        model.load_replay_buffer(args.buffer)
        model.set_random_seed(args.seed)
        stats, fit = replay_diagnostics(model, args.batches)
    except (ValueError, FileNotFoundError, KeyError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    finally:
        env.close()
    print(format_objective_terms(stats))
    print()
    print(format_head_fit(fit))
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["preferences"]:
        return preferences_main(argv[1:])
    if argv[:1] == ["objective"]:
        return objective_main(argv[1:])
    if argv[:1] == ["robustness"]:
        from sb3_raif.zoo.robustness import main as robustness_main

        return robustness_main(argv[1:])
    parser = argparse.ArgumentParser(
        prog="python -m sb3_raif.report",
        description=__doc__.split("\n")[0],
        epilog="python -m sb3_raif.report preferences MODEL ENV --out FILE.png: a model's Figure-3 "
        "strip; python -m sb3_raif.report objective MODEL ENV --buffer PKL: the terms of its G and "
        "its heads' fit; python -m sb3_raif.report robustness DIR...: the fraction of seeds that "
        "reach a goal within a budget",
    )
    parser.add_argument(
        "inputs",
        nargs="+",
        help="rl-zoo3 log folders, or run directories and episode CSVs (NAME=PATH names a group)",
    )
    parser.add_argument(
        "--out", default="report", help="output folder for table.md, table.csv, learning_curves.png"
    )
    parser.add_argument("--label", action="append", default=None, help="group name (once, or once per input)")
    parser.add_argument("--window", type=int, default=100, help="episodes the metrics average over (100)")
    parser.add_argument("--smooth", type=int, default=100, help="moving-average window of the curves (100)")
    parser.add_argument(
        "--offset", type=float, default=None, help="R-S reward offset per step (default: from the run)"
    )
    parser.add_argument(
        "--until-step", type=int, default=None,
        help="rl-zoo3 folders: every run as it stood at this many env steps (an equal budget)",
    )  # fmt: skip
    parser.add_argument(
        "--include-unfinished", action="store_true",
        help="rl-zoo3 folders: also report runs without their final model (a sweep in progress)",
    )  # fmt: skip
    parser.add_argument(
        "--agents", default=None,
        help="rl-zoo3 folders: comma-separated agents to report (raif,raif-no-ig,ppo-state,...; default all)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    zoo = [_is_zoo_folder(Path(item)) for item in args.inputs]
    if any(zoo) and not all(zoo):
        others = ", ".join(item for item, is_zoo in zip(args.inputs, zoo, strict=True) if not is_zoo)
        print(
            f"error: give rl-zoo3 log folders or episode CSVs, not both: {others} is not an rl-zoo3 log "
            "folder (<algo>/<env>_<n>/ folders with Monitor CSVs)",
            file=sys.stderr,
        )
        return 2
    if all(zoo):
        from sb3_raif.zoo.report import write_report

        try:
            agents = None if args.agents is None else [a.strip() for a in args.agents.split(",") if a.strip()]
            write_report(args.inputs, args.out, args.window, args.include_unfinished, args.until_step, agents)
        except (FileNotFoundError, ValueError) as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        print((Path(args.out) / "table.md").read_text())
        print(f"wrote {args.out}/table.md, summary.json and curves_*.png")
        return 0
    try:
        groups = collect_runs(args.inputs, args.label)
        rows = summarize(groups, args.window, args.offset)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    table = format_table(rows, args.window)
    print(table)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(table + "\n")
    with open(out / "table.csv", "w", newline="") as f:
        columns = (
            "group",
            "seeds",
            "acr",
            "acr_std",
            "rs",
            "rs_std",
            "sr",
            "sr_std",
            "episodes",
            "env_steps",
        )
        writer = csv.writer(f)
        writer.writerow(columns)
        for r in rows:
            writer.writerow([r[c] for c in columns])
    png = plot_learning_curves(groups, out / "learning_curves.png", smooth=args.smooth)
    print(f"wrote {out / 'table.md'}, {out / 'table.csv'} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
