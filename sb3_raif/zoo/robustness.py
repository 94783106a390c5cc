"""The robustness protocol: how many seeds of one setting reach a goal within a budget.

One seed is an anecdote; what a setting promises is the fraction of seeds that get there. Given
rl-zoo3 log folders (``python -m sb3_raif.benchmark --out DIR``), :func:`protocol` reads every run
and reports, per agent, env and compute path (the bf16 or float32 conv path that produced it,
from the benchmark's ``done.json``):

* each run's outcome at the budget: the env step at which the success rate over the last
  ``window`` episodes first reached ``goal`` (counting only the episodes that had ended by the
  budget), or the rate over the last ``window`` episodes it had by then;
* the fraction of runs that met the goal, the median first step over all runs (a run that missed
  counts as later than the budget, so the median is "not reached" when half or more missed) and
  the range of the first steps of those that met it;
* the median training minutes and the CPUs the runs ran on.

A run that missed the goal and trained fewer env steps than the budget is not judged at that
budget: the table says how many such runs there are. With several ``--budget`` values (one table
each) the same runs, carried on to the largest (``python -m sb3_raif.benchmark`` with a larger
``--steps``), show the budget at which a setting meets its goal.

``python -m sb3_raif.report robustness DIR [DIR ...] --budget 10000 [12500 ...] --goal 0.9`` prints
it as Markdown (``--out FILE`` also writes it)::

    python -m sb3_raif.report robustness results/protocol --env sb3_raif/PixelMountainCar-v0
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sb3_raif.common.metrics import success_rate
from sb3_raif.common.provenance import cpu_label
from sb3_raif.zoo.logs import ZooRun, find_runs, read_monitor_episodes
from sb3_raif.zoo.report import agent_name, episodes_until, first_step_reaching

__all__ = ["RunOutcome", "format_protocol", "main", "protocol", "run_outcome"]


@dataclass(frozen=True)
class RunOutcome:
    """One run as it stood at the budget.

    :param agent: the algorithm, with ``-no-<part>`` for an ablation (:func:`~sb3_raif.zoo.report.agent_name`)
    :param env_id: the env
    :param seed: the run's seed
    :param first_step: env step at which the windowed success rate first reached the goal, or
        ``None`` if it did not by the budget
    :param success_rate: success rate over the last ``window`` episodes that ended by the budget
    :param minutes: training minutes (``done.json``; of the part up to the budget where a run was
        carried on past it), ``None`` where not recorded
    :param compute_path: ``"bf16"`` or ``"float32"`` (``done.json``), ``"unknown"`` for runs made
        before it was recorded
    :param cpu: the CPU the run ran on, where recorded (:func:`~sb3_raif.common.provenance.cpu_label`)
    :param trained_steps: the env steps the run trained (``done.json``), ``None`` where not recorded
    :param budget: the budget the outcome is taken at
    """

    agent: str
    env_id: str
    seed: int
    first_step: float | None
    success_rate: float
    minutes: float | None
    compute_path: str
    cpu: str | None
    trained_steps: int | None = None
    budget: int = 0

    @property
    def met(self) -> bool:
        """Whether the run reached the goal within the budget."""
        return self.first_step is not None

    @property
    def short(self) -> bool:
        """The run missed the goal and trained fewer env steps than the budget: not judged at it."""
        return not self.met and self.trained_steps is not None and self.trained_steps < self.budget


def _done(run: ZooRun) -> dict:
    from sb3_raif.zoo.runner import DONE_FILE

    try:
        return json.loads((run.path / DONE_FILE).read_text())
    except (OSError, ValueError):
        return {}


def _seconds_to(run: ZooRun, budget: int) -> float | None:
    """The training time of a run up to ``budget``, where a run carried on past it recorded it
    (its ``done_<steps>_steps.json`` of the first part at or past the budget); else the whole run's."""
    from sb3_raif.zoo.runner import earlier_parts

    for steps, path in earlier_parts(run.path):
        if steps >= budget:
            try:
                total = json.loads(path.read_text()).get("wall_time_total_s")
            except (OSError, ValueError):
                break
            return None if total is None else float(total)
    return run.wall_time_s


def run_outcome(run: ZooRun, budget: int, goal: float = 0.9, window: int = 100) -> RunOutcome:
    """A run's :class:`RunOutcome` at ``budget`` env steps.

    :param run: a run folder from :func:`~sb3_raif.zoo.logs.find_runs`
    :param budget: env steps
    :param goal: the success rate to reach (0.9)
    :param window: episodes the success rate is taken over (100)
    """
    episodes = episodes_until(read_monitor_episodes(run.path), budget)
    done = _done(run)
    seconds = _seconds_to(run, budget)
    return RunOutcome(
        agent=agent_name(run),
        env_id=run.env_id,
        seed=run.seed,
        first_step=first_step_reaching(episodes, goal, window),
        success_rate=success_rate(episodes["success"], window),
        minutes=None if seconds is None else seconds / 60.0,
        compute_path=str(done.get("compute_path", "unknown")),
        cpu=cpu_label(done["machine"]) if done.get("machine") else None,
        trained_steps=None if done.get("num_timesteps") is None else int(done["num_timesteps"]),
        budget=budget,
    )


def protocol(
    log_folders: Sequence[str | Path],
    budget: int,
    goal: float = 0.9,
    window: int = 100,
    env_id: str | None = None,
    agents: Sequence[str] | None = None,
) -> dict[tuple[str, str, str], list[RunOutcome]]:
    """Every finished run of the folders, grouped by ``(agent, env, compute path)``, sorted by seed.

    Unfinished runs (no ``done.json`` or final model: a sweep in progress) are left out; a
    finished run shorter than the budget is kept, and counted as not judged there unless it met
    the goal (:attr:`RunOutcome.short`).

    :param log_folders: rl-zoo3 ``-f`` folders
    :param budget: env steps
    :param goal: the success rate to reach
    :param window: episodes the success rate is taken over
    :param env_id: only this env (default all)
    :param agents: only these agents (``raif``, ``raif-no-ig``, ...; default all)
    :raises FileNotFoundError: for a folder that does not exist
    :raises ValueError: when no finished run matches
    """
    groups: dict[tuple[str, str, str], list[RunOutcome]] = {}
    for folder in log_folders:
        if not Path(folder).is_dir():
            raise FileNotFoundError(f"{folder} is not a folder (expected an rl-zoo3 log folder)")
        for run in find_runs(folder):
            if not run.finished or (env_id is not None and run.env_id != env_id):
                continue
            outcome = run_outcome(run, budget, goal, window)
            if agents is not None and outcome.agent not in agents:
                continue
            groups.setdefault((outcome.agent, outcome.env_id, outcome.compute_path), []).append(outcome)
    if not groups:
        raise ValueError(
            f"no finished run in {', '.join(map(str, log_folders))}"
            + (f" for {env_id}" if env_id else "")
            + (f" of agents {', '.join(agents)}" if agents else "")
        )
    return {key: sorted(runs, key=lambda r: r.seed) for key, runs in sorted(groups.items())}


def _median_first(runs: Sequence[RunOutcome]) -> float:
    """Median first step over the runs, a miss counted as later than any hit (``inf``); nan for none."""
    if not runs:
        return math.nan
    return float(np.median([math.inf if r.first_step is None else r.first_step for r in runs]))


def _steps(value: float) -> str:
    if math.isnan(value):
        return "-"
    return "not reached" if math.isinf(value) else f"{value:,.0f}"


def format_protocol(
    groups: dict[tuple[str, str, str], list[RunOutcome]], budget: int, goal: float = 0.9, window: int = 100
) -> str:
    """Markdown: a summary row per group, then every run's cell."""
    lines = [
        f"Goal: a {window}-episode success rate of {goal:g} within {budget:,} env steps.",
        "",
        "| agent | env | compute path | runs meeting the goal | median first step | first steps (met) "
        "| median minutes | CPUs |",
        "|---|---|---|---|---|---|---|---|",
    ]
    detail = [
        "",
        "| agent | env | compute path | seed | first step (or success rate at the budget) | minutes |",
        "|---|---|---|---|---|---|",
    ]
    for (agent, env_id, path), group in groups.items():
        runs = [r for r in group if not r.short]  # the runs judged at this budget
        short = len(group) - len(runs)
        met = [r for r in runs if r.met]
        hits = sorted(r.first_step for r in met if r.first_step is not None)
        spread = f"{hits[0]:,.0f} - {hits[-1]:,.0f}" if hits else "-"
        minutes = [r.minutes for r in group if r.minutes is not None]
        cpus = sorted({r.cpu for r in group if r.cpu}) or ["not recorded"]
        share = f"{len(met)} of {len(runs)} ({len(met) / len(runs):.0%})" if runs else "0 of 0"
        share += f"; {short} not run to {budget:,}" if short else ""
        median_minutes = f"{float(np.median(minutes)):.0f}" if minutes else "-"
        lines.append(
            f"| {agent} | {env_id} | {path} | {share} | {_steps(_median_first(runs))} | {spread} "
            f"| {median_minutes} | {'; '.join(cpus)} |"
        )
        for r in group:
            missed = f"not reached ({r.success_rate:.2f})"
            if r.short:
                missed = f"ran {r.trained_steps:,} steps ({r.success_rate:.2f})"
            cell = missed if r.first_step is None else f"{r.first_step:,.0f}"
            mins = "-" if r.minutes is None else f"{r.minutes:.0f}"
            detail.append(f"| {agent} | {env_id} | {path} | {r.seed} | {cell} | {mins} |")
    return "\n".join(lines + detail)


def main(argv: list[str] | None = None) -> int:
    """``python -m sb3_raif.report robustness``: print (and write) the protocol's table."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_raif.report robustness", description=__doc__.split("\n")[0]
    )
    parser.add_argument("folders", nargs="+", help="rl-zoo3 log folders (python -m sb3_raif.benchmark --out)")
    parser.add_argument(
        "--budget", type=int, nargs="+", default=[10_000], help="env steps (10,000); several: a table each"
    )
    parser.add_argument("--goal", type=float, default=0.9, help="success rate to reach (0.9)")
    parser.add_argument("--window", type=int, default=100, help="episodes of the success rate (100)")
    parser.add_argument("--env", default=None, help="only this env id")
    parser.add_argument("--agents", default=None, help="comma-separated agents (raif,raif-no-ig,...)")
    parser.add_argument("--out", default=None, help="also write the Markdown table to this file")
    args = parser.parse_args(argv)
    if min(args.budget) < 1 or not 0.0 < args.goal <= 1.0 or args.window < 1:
        parser.error("need --budget >= 1, 0 < --goal <= 1 and --window >= 1")
    agents = None if args.agents is None else [a.strip() for a in args.agents.split(",") if a.strip()]
    tables = []
    for budget in args.budget:
        try:
            groups = protocol(args.folders, budget, args.goal, args.window, args.env, agents)
        except (FileNotFoundError, ValueError) as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        tables.append(format_protocol(groups, budget, args.goal, args.window))
    table = "\n\n".join(tables)
    print(table)
    if args.out:
        from sb3_raif.common.atomic import atomic_write_text

        atomic_write_text(Path(args.out), table + "\n")
    return 0
