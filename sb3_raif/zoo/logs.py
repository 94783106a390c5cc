"""Reading rl-zoo3 log folders: the runs, their settings and their training episodes.

rl-zoo3's layout is ``<log folder>/<algo>/<env name>_<n>/`` with SB3 Monitor CSVs
(``<rank>.monitor.csv``: ``r``, ``l``, ``t`` and the ``info_keywords``: ``is_success`` of each
episode's last step, ``episode_success`` when any step succeeded) and ``<env name>/args.yml``,
``config.yml`` (what the run was started with). A run whose ``config.yml`` turns a part off
(``use_<part>: False`` where the algorithm has it on by default, an ablation) is told apart from
the full agent by :attr:`ZooRun.ablated`.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["ZooRun", "find_runs", "read_monitor_episodes"]


@dataclass(frozen=True)
class ZooRun:
    """One rl-zoo3 run folder.

    :param path: the folder ``<log folder>/<algo>/<env name>_<n>``
    :param algo: the algorithm
    :param env_id: the gymnasium id (from ``args.yml``)
    :param seed: the run's seed (from ``args.yml``)
    :param ablated: the parts the run turned off, sorted (``crspp`` for ``use_crspp: False`` in its
        ``config.yml``); empty for the full agent
    """

    path: Path
    algo: str
    env_id: str
    seed: int
    ablated: tuple[str, ...] = ()

    @property
    def finished(self) -> bool:
        """The run reached its budget: the benchmark's ``done.json`` (kept with the small log files
        when the models are not) or rl-zoo3's final model ``<env name>.zip``; not while the
        benchmark carries it on to a larger budget (its old ``done.json`` set aside, no new one)."""
        from huggingface_sb3 import EnvironmentName

        from sb3_raif.zoo.runner import DONE_FILE, extended_from

        if (self.path / DONE_FILE).exists():
            return True
        final_model = self.path / f"{EnvironmentName(self.env_id)}.zip"
        return extended_from(self.path) is None and final_model.exists()

    @property
    def wall_time_s(self) -> float | None:
        """Training wall time from the benchmark's ``done.json`` (over all attempts when it was
        resumed; ``None`` when the run has none or its total was not recorded)."""
        from sb3_raif.zoo.runner import DONE_FILE

        try:
            done = json.loads((self.path / DONE_FILE).read_text())
        except (OSError, ValueError):
            return None
        total = done.get(
            "wall_time_total_s", done.get("wall_time_s") if not done.get("resumed_from") else None
        )
        return None if total is None else float(total)


def _args_of(folder: Path) -> dict | None:
    import yaml

    for args_file in folder.glob("*/args.yml"):
        with open(args_file) as handle:
            data = yaml.load(handle, Loader=yaml.UnsafeLoader)
        if isinstance(data, dict) and data.get("env"):
            return data
    return None


def _parts_on_by_default(algo: str) -> frozenset[str]:
    """The algorithm's ``use_<part>`` arguments that default to True: the parts an ablation can turn
    off (``use_sde: False`` of SAC, off by default anyway, is no ablation)."""
    import inspect

    from rl_zoo3.utils import ALGOS

    from sb3_raif.zoo import register_algos

    register_algos()
    cls = ALGOS.get(algo)
    if cls is None:
        return frozenset()
    parameters = inspect.signature(cls.__init__).parameters.values()
    return frozenset(p.name for p in parameters if p.name.startswith("use_") and p.default is True)


def _ablated_of(folder: Path, algo: str) -> tuple[str, ...]:
    """The parts a run's ``config.yml`` (its hyperparameters, overrides included) turned off."""
    import yaml

    for config_file in folder.glob("*/config.yml"):
        with open(config_file) as handle:
            config = yaml.load(handle, Loader=yaml.UnsafeLoader)
        if isinstance(config, dict):
            switches = _parts_on_by_default(algo)
            return tuple(sorted(key.removeprefix("use_") for key in switches if config.get(key) is False))
    return ()


def find_runs(log_folder: str | Path) -> list[ZooRun]:
    """Every run folder with Monitor logs under an rl-zoo3 log folder, sorted by algo, ablated
    parts (the full agent first, then single ablations), env, seed."""
    runs = []
    for algo_dir in sorted(p for p in Path(log_folder).iterdir() if p.is_dir()):
        for folder in sorted(algo_dir.iterdir()):
            if not folder.is_dir() or not any(folder.glob("*monitor.csv")):
                continue
            args = _args_of(folder)
            if args is None:
                continue
            seed = int(args.get("seed") or 0)
            runs.append(
                ZooRun(folder, algo_dir.name, str(args["env"]), seed, _ablated_of(folder, algo_dir.name))
            )
    return sorted(runs, key=lambda r: (r.algo, len(r.ablated), r.ablated, r.env_id, r.seed))


def _read_monitor(path: Path) -> tuple[dict, list[dict]]:
    with open(path) as handle:
        header = json.loads(handle.readline()[1:])
        return header, list(csv.DictReader(handle))


def _flag(value: str | None) -> bool:
    return str(value).strip().lower() in ("true", "1", "1.0")


def read_monitor_episodes(folder: str | Path) -> dict[str, np.ndarray]:
    """The run's episodes in the order they ended, as the columns ``return``, ``length``,
    ``success``, ``env_steps`` (cumulative agent steps over all envs at each episode end) and ``time``.

    An episode succeeds when any of its steps did (the ``episode_success`` column; CSVs without it,
    of runs made before it was recorded, give the last step's ``is_success``, the same for tasks that
    end on success). A resumed run appended to its CSVs with a new clock; times are made monotonic
    per file before the files (one per env) are merged.
    """
    rows: list[tuple[float, float, int, bool]] = []
    for path in sorted(Path(folder).glob("*monitor.csv")):
        header, records = _read_monitor(path)
        offset, last = float(header.get("t_start", 0.0)), -np.inf
        for record in records:
            t = float(record["t"]) + offset
            if t < last:  # the clock of a resumed run restarts
                offset += last - t
                t = last
            last = t
            success = _flag(record.get("episode_success") or record.get("is_success"))
            rows.append((t, float(record["r"]), int(record["l"]), success))
    rows.sort(key=lambda row: row[0])
    times = np.array([r[0] for r in rows], dtype=np.float64)
    lengths = np.array([r[2] for r in rows], dtype=np.int64)
    return {
        "return": np.array([r[1] for r in rows], dtype=np.float64),
        "length": lengths,
        "success": np.array([r[3] for r in rows], dtype=bool),
        "env_steps": np.cumsum(lengths),
        "time": times - times[0] if len(times) else times,
    }
