"""``python -m sb3_raif.report``: the results report, and the dispatch to the other commands."""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from sb3_raif.report import __doc__ as _PACKAGE_DOC
from sb3_raif.report.episodes import collect_runs, format_table, plot_learning_curves, summarize
from sb3_raif.report.objective import objective_main
from sb3_raif.report.preferences import preferences_main

__all__ = ["main"]


def _is_zoo_folder(path: Path) -> bool:
    """An rl-zoo3 log folder: ``<algo>/<env>_<n>/`` folders with Monitor CSVs."""
    return path.is_dir() and any(path.glob("*/*_*/*monitor.csv"))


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
        description=(_PACKAGE_DOC or "").split("\n")[0],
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

        if args.label:
            print(
                "error: --label names groups of run directories and episode CSVs; the runs of rl-zoo3 "
                "folders are grouped by agent (--agents picks them)",
                file=sys.stderr,
            )
            return 2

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
