"""Checkpoints that keep the last K and a resume helper, on top of SB3's ``CheckpointCallback``.

SB3's callback writes ``<prefix>_<steps>_steps.zip`` (and, with ``save_replay_buffer=True``,
``<prefix>_replay_buffer_<steps>_steps.pkl``, with ``save_vecnormalize=True``
``<prefix>_vecnormalize_<steps>_steps.pkl``) every ``save_freq`` calls and never removes one. A
world-model agent's replay buffer is gigabytes, so :class:`KeepLastCheckpoints` deletes all but the
newest ``keep_last`` checkpoints after each save; :func:`latest_checkpoint` finds the newest
complete one to resume from.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from stable_baselines3.common.callbacks import CheckpointCallback

__all__ = ["Checkpoint", "KeepLastCheckpoints", "checkpoint_of", "latest_checkpoint", "list_checkpoints"]


class Checkpoint(NamedTuple):
    """One saved checkpoint: the env steps, the model file and (where saved) the buffer file.

    :param steps: ``num_timesteps`` at the save
    :param model: the model zip
    :param replay_buffer: the replay buffer pickle, or None
    :param vecnormalize: the VecNormalize pickle, or None
    """

    steps: int
    model: Path
    replay_buffer: Path | None
    vecnormalize: Path | None


def list_checkpoints(folder: str | Path, name_prefix: str = "rl_model") -> list[Checkpoint]:
    """The checkpoints of ``name_prefix`` in ``folder``, oldest first (by env steps)."""
    folder = Path(folder)
    pattern = re.compile(rf"^{re.escape(name_prefix)}_(\d+)_steps\.zip$")
    found = []
    for path in folder.glob(f"{name_prefix}_*_steps.zip") if folder.is_dir() else []:
        match = pattern.match(path.name)
        if match is None:
            continue
        steps = int(match.group(1))
        buffer = folder / f"{name_prefix}_replay_buffer_{steps}_steps.pkl"
        vecnorm = folder / f"{name_prefix}_vecnormalize_{steps}_steps.pkl"
        found.append(
            Checkpoint(
                steps, path, buffer if buffer.exists() else None, vecnorm if vecnorm.exists() else None
            )
        )
    return sorted(found)


def checkpoint_of(model_path: str | Path) -> Checkpoint | None:
    """The checkpoint a model file ``<prefix>_<steps>_steps.zip`` belongs to (with its buffer), or None."""
    path = Path(model_path)
    match = re.match(r"^(.*)_(\d+)_steps\.zip$", path.name)
    if match is None:
        return None
    for checkpoint in list_checkpoints(path.parent, match.group(1)):
        if checkpoint.model.name == path.name:
            return checkpoint
    return None


def latest_checkpoint(
    folder: str | Path, name_prefix: str = "rl_model", need_replay_buffer: bool = True
) -> Checkpoint | None:
    """The newest checkpoint in ``folder`` (with its replay buffer if ``need_replay_buffer``), or None.

    Resume from it with ``RAIF.load(cp.model, env)``, ``model.load_replay_buffer(cp.replay_buffer)``
    and ``model.learn(total - model.num_timesteps, reset_num_timesteps=False)``.
    """
    for checkpoint in reversed(list_checkpoints(folder, name_prefix)):
        if checkpoint.replay_buffer is not None or not need_replay_buffer:
            return checkpoint
    return None


class KeepLastCheckpoints(CheckpointCallback):
    """SB3's ``CheckpointCallback`` that keeps only the newest ``keep_last`` checkpoints.

    Each save happens at the end of the rollout in which ``save_freq`` was reached, once that
    step's transition is in the replay buffer (SB3's callback saves before it is stored, so its
    buffer lags the model by one transition). Saves are atomic (RAIF's ``save`` and
    ``save_replay_buffer`` write a temporary file, then rename), and older checkpoints are removed
    only after the new one is complete, so an interrupted save leaves a complete checkpoint.

    :param save_freq: save every ``save_freq`` calls of the callback (env steps / n_envs)
    :param save_path: folder of the checkpoints
    :param name_prefix: file name prefix
    :param save_replay_buffer: save the replay buffer too (needed to resume without loss)
    :param save_vecnormalize: save the VecNormalize statistics too
    :param keep_last: number of checkpoints kept (>= 1)
    :param verbose: verbosity
    :param on_save: called with ``num_timesteps`` after each complete save (and its pruning)
    :param save_at_end: also save when training ends off the ``save_freq`` grid, so the newest
        checkpoint is the trained model itself and a finished run can be carried on from it
    """

    def __init__(
        self,
        save_freq: int,
        save_path: str,
        name_prefix: str = "rl_model",
        save_replay_buffer: bool = True,
        save_vecnormalize: bool = False,
        keep_last: int = 2,
        verbose: int = 0,
        on_save: Callable[[int], None] | None = None,
        save_at_end: bool = False,
    ):
        if keep_last < 1:
            raise ValueError(f"keep_last must be >= 1, got {keep_last}")
        super().__init__(save_freq, save_path, name_prefix, save_replay_buffer, save_vecnormalize, verbose)
        self.keep_last = int(keep_last)
        self.on_save = on_save
        self.save_at_end = bool(save_at_end)
        self._pending = False

    def _on_step(self) -> bool:
        # SB3 calls on_step after env.step but before the step's transition enters the replay
        # buffer; saving then would leave the buffer one transition behind the model's
        # num_timesteps. The save waits for the end of the rollout (one env step for RAIF).
        if self.n_calls % self.save_freq == 0:
            self._pending = True
        return True

    def _on_rollout_end(self) -> None:
        if self._pending:
            self._pending = False
            self._save()

    def _on_training_end(self) -> None:
        self._on_rollout_end()
        if not self.save_at_end:
            return
        newest = list_checkpoints(self.save_path, self.name_prefix)
        if not newest or newest[-1].steps != self.num_timesteps:
            self._save()

    def _save(self) -> None:
        """Save a checkpoint now, then prune the older ones and report the save."""
        # SB3's save runs when n_calls is a multiple of save_freq: every call is, at 1.
        save_freq, self.save_freq = self.save_freq, 1
        try:
            super()._on_step()
        finally:
            self.save_freq = save_freq
        self._prune()
        if self.on_save is not None:
            self.on_save(self.num_timesteps)

    def _prune(self) -> None:
        for old in list_checkpoints(self.save_path, self.name_prefix)[: -self.keep_last]:
            for path in (old.model, old.replay_buffer, old.vecnormalize):
                if path is not None:
                    path.unlink(missing_ok=True)
