"""The dual replay of R-AIF (Algorithm 2, appendix "Training R-AIF Agent"): M and the positive M+.

Every finished episode stays in the normal buffer M with its self-revision labels; episodes with at
least one success step are also copied into the positive buffer M+. Updates draw their batch
alternately from M and M+ by a global update counter, once M+ holds ``B x T`` rows (until then from
M). The authors' code restarted that counter every env step, so it never sampled M+; ours counts
updates over the whole run (and across save/load, since the counter lives in the algorithm).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecNormalize

from sb3_raif.common.buffers import SequenceReplayBuffer, SequenceSamples

#: Per-row labels of the R-AIF parts: preference rate of the observation (CRSPP, eq. 5), the soft
#: actor-refresh weight of the action taken there (eq. 10), whether that action was the expert's, and
#: whether the observation is a success (``info["is_success"]`` of the step that reached it).
RAIF_EXTRA_KEYS = ("rho", "refresh_weight", "is_expert", "is_success")


class DualSequenceReplayBuffer(SequenceReplayBuffer):
    """A :class:`SequenceReplayBuffer` (M) that holds a second one for successful episodes (M+).

    :param buffer_size: rows of M over all envs
    :param observation_space: observation space (CHW images)
    :param action_space: action space
    :param device: torch device of the samples
    :param n_envs: number of envs
    :param optimize_memory_usage: not supported (see :class:`SequenceReplayBuffer`)
    :param handle_timeout_termination: truncations keep ``cont = 1``
    :param positive_buffer_size: rows of M+ (default: ``buffer_size``, as the authors' code, whose
        positive replay is made with the same size as the normal one)
    :param extra_keys: per-row fields; :data:`RAIF_EXTRA_KEYS` are always registered
    :param info_keys: info entries recorded per row; ``is_success`` always is
    :param storage: ``"memory"`` or ``"disk"``, for M and M+ alike (see :class:`SequenceReplayBuffer`)
    :param storage_path: directory of M's files with disk storage; M+ keeps its files in its
        ``positive/`` subdirectory, so one directory (and one temp dir when None) holds both
    :param report_memory: log one size report for M and M+ together at setup, and warn when they
        will not fit (see :meth:`SequenceReplayBuffer.memory_report`)
    :param replay_running_episodes: M samples windows that reach into an unfinished episode (see
        :class:`SequenceReplayBuffer`); M+ only ever holds ended episodes
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        positive_buffer_size: int | None = None,
        extra_keys: Sequence[str] | Mapping[str, float] = (),
        info_keys: Sequence[str] = (),
        storage: str = "memory",
        storage_path: str | os.PathLike | None = None,
        report_memory: bool = True,
        replay_running_episodes: bool = True,
    ):
        keys = dict.fromkeys(RAIF_EXTRA_KEYS, 0.0)
        keys.update(extra_keys if isinstance(extra_keys, Mapping) else dict.fromkeys(extra_keys, 0.0))
        infos = tuple(dict.fromkeys(("is_success", *info_keys)))
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
            extra_keys=keys,
            info_keys=infos,
            storage=storage,
            storage_path=storage_path,
            # M and M+ are reported (and checked against RAM or disk) together, below.
            report_memory=False,
            replay_running_episodes=replay_running_episodes,
        )
        size = positive_buffer_size if positive_buffer_size is not None else buffer_size
        self.positive = SequenceReplayBuffer(
            size,
            observation_space,
            action_space,
            device=self.device,
            n_envs=1,
            handle_timeout_termination=handle_timeout_termination,
            extra_keys=keys,
            storage=storage,
            storage_path=None if self.storage_path is None else os.path.join(self.storage_path, "positive"),
            report_memory=False,
        )
        # An unpickled M+ then makes its temp dir where M makes its own, not inside M's directory.
        self.positive._restore_parent = self._restore_parent
        self.positive_episodes = 0
        if report_memory:
            self._report_memory()

    # The positive buffer follows the device the algorithm assigns (e.g. after load_replay_buffer).
    @property
    def device(self) -> th.device:
        return self._device

    @device.setter
    def device(self, value: th.device | str) -> None:
        self._device = th.device(value) if isinstance(value, str) else value
        positive = self.__dict__.get("positive")
        if positive is not None:
            positive.device = self._device

    def add_positive(self, env_index: int, rows: np.ndarray) -> np.ndarray:
        """Copy stored rows of one env (a finished episode, labels included) into M+.

        :return: the rows M+ stored them in
        """
        stored = self.positive.add_episode(self.get_rows(env_index, rows), env_index=0)
        self.positive_episodes += 1
        return stored

    def positive_ready(self, batch_size: int, seq_len: int) -> bool:
        """M+ holds ``batch_size * seq_len`` rows and at least one window of ``seq_len``."""
        return self.positive.size() >= batch_size * seq_len and self.positive.n_valid_windows(seq_len) > 0

    def sample_alternating(
        self, update_index: int, batch_size: int, seq_len: int, env: VecNormalize | None = None
    ) -> tuple[SequenceSamples, bool]:
        """The batch of update number ``update_index``: odd updates from M+ once it is ready.

        :return: the batch and whether it came from M+
        """
        if update_index % 2 == 1 and self.positive_ready(batch_size, seq_len):
            return self.positive.sample(batch_size, seq_len, env=env), True
        return self.sample(batch_size, seq_len, env=env), False

    def memory_bytes(self) -> int:
        return super().memory_bytes() + self.positive.memory_bytes()

    def _storage_buffers(self) -> list[SequenceReplayBuffer]:
        return [self, self.positive]
