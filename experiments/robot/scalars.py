"""A training run's TensorBoard scalars as one CSV, a row per logged step, a column per tag.

    python experiments/robot/scalars.py TB_RUN_DIR > scalars.csv

``TB_RUN_DIR`` is one run's folder of event files (``-tb ROOT`` of the benchmark writes
``ROOT/<algo>/<env name>_<seed>/<Algo>_1``). Tags missing at a step are left empty.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def scalars(run_dir: str | Path) -> tuple[list[str], dict[int, dict[str, float]]]:
    """The run's scalar tags (sorted) and their values by step."""
    if not any(Path(run_dir).glob("events.out.tfevents.*")):
        raise FileNotFoundError(f"no TensorBoard event files in {run_dir} (expected events.out.tfevents.*)")
    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})  # 0: keep every point
    events.Reload()
    tags = sorted(events.Tags()["scalars"])
    by_step: dict[int, dict[str, float]] = {}
    for tag in tags:
        for point in events.Scalars(tag):
            by_step.setdefault(point.step, {})[tag] = point.value
    return tags, by_step


def write_csv(run_dir: str | Path, out=sys.stdout) -> None:
    tags, by_step = scalars(run_dir)
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["step", *tags])
    for step in sorted(by_step):
        row = by_step[step]
        writer.writerow([step, *(f"{row[t]:.6g}" if t in row else "" for t in tags)])


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    write_csv(parser.parse_args().run_dir)
