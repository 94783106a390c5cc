"""Per-episode metrics for any SB3 algorithm: the paper's ACR, SR and R-S, logged and written to a CSV.

:class:`EpisodeMetricsCallback` watches ``self.locals["dones"]`` / ``self.locals["infos"]`` of the
algorithm's rollout loop (on- and off-policy algorithms both expose them), keeps one record per
finished episode of each env, logs ``rollout/acr``, ``rollout/success_rate`` and
``rollout/relative_stability`` (over the last ``window`` episodes, :mod:`sb3_raif.common.metrics`)
through the model's logger, and appends each episode to a CSV that ``python -m sb3_raif.report``
reads. A small JSON next to the CSV (``<name>.meta.json``) keeps the env id and the R-S offset.

Episode return and length come from Monitor's ``info["episode"]`` when the env is Monitor-wrapped
(SB3 does that for envs it builds), otherwise from the rewards of the steps (the original rewards
when the env is wrapped in ``VecNormalize``). An episode succeeds when any of its steps has
``info["is_success"]``. Lengths count agent steps (``env.step`` calls), as Monitor does; the R-S
offset is per such step.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import unwrap_vec_normalize

from sb3_raif.common.atomic import atomic_write_text
from sb3_raif.common.metrics import (
    average_cumulative_reward,
    relative_stability,
    success_rate,
)
from sb3_raif.envs.suites import SUITES, suite_of

__all__ = ["CSV_COLUMNS", "EpisodeMetricsCallback", "default_offset", "read_episodes_csv"]

#: Columns of the per-episode CSV, in order.
CSV_COLUMNS = ("episode", "return", "length", "success", "env_steps", "env_index", "wall_time")


def default_offset(env_id: str | None) -> float | None:
    """The relative-stability offset of the env's suite (``Suite.rs_offset``), or ``None``."""
    suite = suite_of(env_id)
    return suite.rs_offset if suite is not None else None


def read_episodes_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a per-episode CSV written by :class:`EpisodeMetricsCallback` into column arrays."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [
            c for c in ("return", "length", "success", "env_steps") if c not in (reader.fieldnames or ())
        ]
        if missing:
            raise ValueError(
                f"{path}: not an episode CSV, missing columns {missing} (has {reader.fieldnames})"
            )
        rows = list(reader)
    out: dict[str, np.ndarray] = {}
    for col in reader.fieldnames or ():
        values = [row[col] for row in rows]
        if col == "success":
            out[col] = np.array([v.strip().lower() in ("1", "true", "1.0") for v in values], dtype=bool)
        elif col in ("episode", "length", "env_steps", "env_index"):
            out[col] = np.array([int(float(v)) for v in values], dtype=np.int64)
        else:
            out[col] = np.array([float(v) for v in values], dtype=np.float64)
    return out


class EpisodeMetricsCallback(BaseCallback):
    """Logs the paper's metrics over the last ``window`` episodes and writes every episode to a CSV.

    Works with any SB3 algorithm (on- or off-policy) and any number of envs::

        model = PPO("MlpPolicy", "sb3_raif/PixelMountainCar-State-v0")
        model.learn(50_000, callback=EpisodeMetricsCallback("logs/ppo_mc/episodes.csv"))

    :param csv_path: the per-episode CSV (appended to; created with a header when new or empty). Default:
        ``episodes.csv`` in the model logger's folder when it has one, else no CSV.
    :param window: episodes the logged metrics average over (100 in the paper)
    :param offset: per-step reward offset of relative stability. Default: chosen from the env id's suite
        (:mod:`sb3_raif.envs.suites`); required when the suite has none.
    :param env_id: the env id, for the offset and the CSV's metadata; default: read from the training env
    :param verbose: 1 prints one line per finished episode
    """

    def __init__(
        self,
        csv_path: str | os.PathLike | None = None,
        window: int = 100,
        offset: float | None = None,
        env_id: str | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        if int(window) != window or window <= 0:
            raise ValueError(f"window must be a positive integer, got {window}")
        self.window = int(window)
        self.csv_path = Path(csv_path) if csv_path is not None else None
        self.offset = None if offset is None else float(offset)
        self.env_id = env_id
        #: One dict per finished episode (the CSV's columns), oldest first.
        self.episodes: list[dict[str, Any]] = []
        self._file: Any = None  # the open CSV (kept open across steps)
        self._writer: Any = None
        self._start_time: float | None = None
        self._ep_return = np.zeros(0)
        self._ep_length = np.zeros(0, dtype=np.int64)
        self._ep_success = np.zeros(0, dtype=bool)

    # -- setup -------------------------------------------------------------------------------------

    def _init_callback(self) -> None:
        n_envs = self.training_env.num_envs
        self._ep_return = np.zeros(n_envs)
        self._ep_length = np.zeros(n_envs, dtype=np.int64)
        self._ep_success = np.zeros(n_envs, dtype=bool)
        if self.env_id is None:
            self.env_id = self._training_env_id()
        if self.offset is None:
            self.offset = default_offset(self.env_id)
            if self.offset is None:
                raise ValueError(
                    f"EpisodeMetricsCallback: no default relative-stability offset for {self.env_id!r} "
                    f"(defaults exist for the sb3_raif suites "
                    f"{sorted(k for k, v in SUITES.items() if v.rs_offset is not None)}); pass offset=..."
                )
        if self.csv_path is None:
            log_dir = self.logger.get_dir() if self.logger is not None else None
            if log_dir:
                self.csv_path = Path(log_dir) / "episodes.csv"
        if self._start_time is None:
            self._start_time = time.time()
        if self.csv_path is not None and self._file is None:
            self._open_csv()

    def _training_env_id(self) -> str | None:
        try:
            spec = self.training_env.get_attr("spec", indices=[0])[0]
        except (AttributeError, IndexError):  # pragma: no cover - exotic VecEnvs
            return None
        return getattr(spec, "id", None)

    def _open_csv(self) -> None:
        assert self.csv_path is not None
        self.csv_path.parent.mkdir(parents=True, exist_ok=True)
        if self.csv_path.exists() and self.csv_path.stat().st_size > 0 and not self.episodes:
            # Resume: earlier episodes count towards the window, numbering continues.
            old = read_episodes_csv(self.csv_path)
            self._warn_if_another_run(old)
            for i in range(len(old["return"])):
                self.episodes.append({col: old[col][i].item() for col in CSV_COLUMNS if col in old})
            new_file = False
        else:
            new_file = not self.csv_path.exists() or self.csv_path.stat().st_size == 0
        self._file = open(self.csv_path, "a", newline="")  # noqa: SIM115 - kept open across steps
        self._writer = csv.DictWriter(self._file, fieldnames=CSV_COLUMNS)
        if new_file:
            self._writer.writeheader()
            self._file.flush()
        meta = {"env_id": self.env_id, "offset": self.offset, "window": self.window}
        if self.model is not None:
            meta["algo"] = type(self.model).__name__
        atomic_write_text(self.meta_path, json.dumps(meta, indent=2) + "\n")

    def _warn_if_another_run(self, old: dict[str, np.ndarray]) -> None:
        """A CSV that already reaches past the model's step count is not this run's history."""
        now = int(getattr(self.model, "num_timesteps", 0) or 0)
        last = int(old["env_steps"][-1]) if len(old["env_steps"]) else 0
        if last > now:
            warnings.warn(
                f"{self.csv_path} holds {len(old['env_steps'])} episodes up to env step {last}, but the "
                f"model is at step {now}: the new episodes are appended after an earlier run's (a fresh "
                "learn(), or a resume from an older checkpoint), so the file's curves and windows mix "
                "runs. Pass a new csv_path or delete the file for a new run.",
                stacklevel=3,
            )

    @property
    def meta_path(self) -> Path:
        """The JSON next to the CSV with the env id and the R-S offset (read by the report)."""
        assert self.csv_path is not None
        return self.csv_path.with_name(self.csv_path.stem + ".meta.json")

    # -- per step ----------------------------------------------------------------------------------

    def _on_step(self) -> bool:
        dones = np.asarray(self.locals["dones"], dtype=bool).reshape(-1)
        infos = self.locals["infos"]
        rewards = self._original_rewards()
        if rewards is not None:
            self._ep_return += rewards
        self._ep_length += 1
        for i, info in enumerate(infos):
            if info.get("is_success", False):
                self._ep_success[i] = True
        for i in np.flatnonzero(dones):
            self._finish_episode(int(i), infos[i])
        return True

    def _original_rewards(self) -> np.ndarray | None:
        vec_normalize = unwrap_vec_normalize(self.training_env)
        if vec_normalize is not None:
            return np.asarray(vec_normalize.get_original_reward(), dtype=np.float64).reshape(-1)
        for key in ("rewards", "reward"):
            if key in self.locals:
                return np.asarray(self.locals[key], dtype=np.float64).reshape(-1)
        return None

    def _finish_episode(self, i: int, info: dict) -> None:
        episode = info.get("episode")
        if episode is not None:
            ret, length = float(episode["r"]), int(episode["l"])
        else:
            ret, length = float(self._ep_return[i]), int(self._ep_length[i])
        record = {
            "episode": len(self.episodes),
            "return": ret,
            "length": length,
            "success": bool(self._ep_success[i]),
            "env_steps": int(self.num_timesteps),
            "env_index": i,
            "wall_time": round(time.time() - (self._start_time or time.time()), 3),
        }
        self.episodes.append(record)
        self._ep_return[i], self._ep_length[i], self._ep_success[i] = 0.0, 0, False
        if self._writer is not None:
            self._writer.writerow({**record, "success": int(record["success"])})
            self._file.flush()
        values = self.metrics()
        for key, value in values.items():
            self.logger.record(f"rollout/{key}", value)
        if self.verbose:
            print(
                f"episode {record['episode']} (env {i}): return {ret:.2f}, length {length}, "
                f"success {record['success']}; acr {values['acr']:.2f}, sr {values['success_rate']:.2f}"
            )

    # -- results -----------------------------------------------------------------------------------

    def metrics(self) -> dict[str, float]:
        """``acr``, ``success_rate`` and ``relative_stability`` over the last ``window`` episodes."""
        returns = [e["return"] for e in self.episodes]
        lengths = [e["length"] for e in self.episodes]
        successes = [e["success"] for e in self.episodes]
        return {
            "acr": average_cumulative_reward(returns, self.window),
            "success_rate": success_rate(successes, self.window),
            "relative_stability": relative_stability(
                returns, lengths, float(self.offset or 0.0), self.window
            ),
        }

    def _on_training_end(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        """Close the CSV (it is also closed when the callback is garbage collected)."""
        if self._file is not None:
            self._file.close()
            self._file, self._writer = None, None

    def __del__(self):
        with contextlib.suppress(Exception):  # interpreter shutdown
            self.close()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_file"], state["_writer"] = None, None
        return state
