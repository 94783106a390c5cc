"""Episode-aware sequence replay for the R-AIF world-model agent.

The buffer stores experience in the DreamerV3 *row* format instead of SB3's ``(obs, next_obs)``
transition format: each row holds one observation ``o_t`` together with the action ``a_{t-1}`` that
led to it, the reward ``r_t`` received on arriving there and the episode flags. Every observation is
therefore stored exactly once, and a sequence model can be trained on windows of consecutive rows.

Ring layout (per env ``i``, ``C = buffer_size // n_envs`` rows)::

    rows of env i, oldest -> newest (ring index = absolute row counter % C)
    | o_0 a=0 r=0 first | o_1 a_0 r_1 | ... | o_L a_{L-1} r_L last | o'_0 a=0 r=0 first | ...

Each env advances at its own rate (an episode's first ``add()`` writes two rows), so write positions
``pos`` and ``full`` are per-env arrays here, unlike SB3's scalar ones.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer
from stable_baselines3.common.vec_env import VecNormalize

# The unpickling steps keep their old import path too: pickles of earlier versions name them here.
from sb3_raif.common.buffer_storage import (  # noqa: F401
    _MARKER,
    STORAGE_MODES,
    ReplayBufferMemoryWarning,
    StorageMixin,
    _new_owned_dir,
    _OwnedDir,
    _PickledChunk,
    _PickledMemmap,
    _restore_memmap,
    _restore_memmap_from_array,
    _RestoreDir,
    _skipped_chunk,
    _write_chunk,
)

__all__ = [
    "RESERVED_KEYS",
    "STORAGE_MODES",
    "ReplayBufferMemoryWarning",
    "SequenceReplayBuffer",
    "SequenceSamples",
]

logger = logging.getLogger("sb3_raif.buffers")

#: Keys of the row format; extra fields may not reuse them.
RESERVED_KEYS = ("obs", "action", "reward", "is_first", "is_terminal", "is_last", "cont", "extras")

# Internal key used when the observation space is not a Dict, so that all observation code can
# iterate over a dict of arrays.
_SINGLE = "__obs__"


def _check_arguments(
    buffer_size: int,
    observation_space: spaces.Space,
    n_envs: int,
    optimize_memory_usage: bool,
    storage: str,
    storage_path: str | os.PathLike | None,
) -> None:
    """The argument checks of :class:`SequenceReplayBuffer`, each a ``ValueError`` saying what fits."""
    if optimize_memory_usage:
        raise ValueError(
            "SequenceReplayBuffer does not support optimize_memory_usage=True: its rows already store "
            "each observation once (there is no separate next_obs array to drop)."
        )
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    if buffer_size < 1:
        raise ValueError(f"buffer_size must be >= 1, got {buffer_size}")
    if isinstance(observation_space, spaces.Dict):
        for key, sub in observation_space.spaces.items():
            if isinstance(sub, (spaces.Dict, spaces.Tuple)):
                raise ValueError(f"Nested observation spaces are not supported (key {key!r})")
    if storage not in STORAGE_MODES:
        raise ValueError(f"storage must be one of {STORAGE_MODES}, got {storage!r}")
    if storage_path is not None and storage != "disk":
        raise ValueError(
            f"storage_path is only used with storage='disk', got storage={storage!r}; pass "
            "storage='disk' to keep the buffer in files there"
        )


def _extra_defaults(extra_keys: Sequence[str] | Mapping[str, float]) -> dict[str, float]:
    """``{name: fill value}`` of the extra per-row fields (names, or a mapping name -> fill value)."""
    if isinstance(extra_keys, Mapping):
        defaults = {str(k): float(v) for k, v in extra_keys.items()}
    else:
        if isinstance(extra_keys, str):
            # A bare string would otherwise be split into one key per character.
            extra_keys = (extra_keys,)
        defaults = {str(k): 0.0 for k in extra_keys}
        if len(defaults) != len(extra_keys):
            raise ValueError(f"Duplicate names in extra_keys: {tuple(extra_keys)}")
    for key in defaults:
        if key in RESERVED_KEYS or key == _SINGLE:
            raise ValueError(f"Extra key {key!r} collides with a reserved row field {RESERVED_KEYS}")
    return defaults


class SequenceSamples(NamedTuple):
    """A ``B x T`` batch of windows of consecutive rows, as torch tensors on the buffer's device.

    :param obs: observations ``(B, T, *obs_shape)`` in their storage dtype (images stay uint8), or a
        dict of such tensors for Dict observation spaces
    :param action: ``a_{t-1}``, the action that led to ``o_t``, ``(B, T, action_dim)`` float32
    :param reward: ``r_t``, received on arriving at ``o_t``, ``(B, T)`` float32
    :param cont: continue target ``1 - is_terminal`` (stays 1 on truncation), ``(B, T)`` float32
    :param is_first: ``(B, T)`` float32, forced to 1 at ``t = 0`` so the model resets its state there
    :param is_terminal: ``(B, T)`` float32, ``o_t`` is a true MDP terminal
    :param is_last: ``(B, T)`` float32, the episode ended at ``o_t`` (termination or truncation)
    :param extras: the registered per-row float32 fields, each ``(B, T)``
    """

    obs: th.Tensor | dict[str, th.Tensor]
    action: th.Tensor
    reward: th.Tensor
    cont: th.Tensor
    is_first: th.Tensor
    is_terminal: th.Tensor
    is_last: th.Tensor
    extras: dict[str, th.Tensor]


class SequenceReplayBuffer(StorageMixin, BaseBuffer):
    """Episode-aware sequence replay buffer in DreamerV3 row format.

    Used by an ``OffPolicyAlgorithm`` subclass through SB3's ``_store_transition``, which calls
    :meth:`add` with the arrays of one vectorised env step.

    :param buffer_size: total number of rows over all envs; each env gets ``buffer_size // n_envs``
    :param observation_space: observation space (``Box``, ``Discrete``, ``MultiDiscrete``,
        ``MultiBinary`` or a flat ``Dict`` of those); images are expected CHW uint8 as SB3's
        ``VecTransposeImage`` delivers them
    :param action_space: action space; actions are stored as float32 vectors of ``action_dim``
    :param device: torch device the samples are put on
    :param n_envs: number of parallel envs
    :param optimize_memory_usage: accepted because ``OffPolicyAlgorithm._setup_model`` always passes
        it; must be False (rows already store every observation once, and SB3's truncation code
        for that option assumes its own buffer layout)
    :param handle_timeout_termination: as in SB3: when True, a ``done`` with
        ``info["TimeLimit.truncated"]`` is a truncation (``is_terminal`` False, ``cont`` stays 1);
        when False every ``done`` counts as a terminal
    :param extra_keys: names of extra per-row float32 fields (e.g. ``("rho", "refresh_weight",
        "is_expert")``), or a mapping name -> fill value written into new rows (default 0.0)
    :param info_keys: extra keys filled by :meth:`add` from each step's info dict (e.g.
        ``("is_success",)``), on the row of the observation that step reached
    :param storage: where the storage arrays live. ``"memory"``: numpy arrays in RAM (``np.zeros``,
        so pages cost RAM only once written). ``"disk"``: one ``numpy.memmap`` file per array, for
        buffers larger than RAM (1M rows of three 3x64x64 cameras are about 37 GB); the OS page cache
        keeps recently used rows in RAM and writes the rest back, and sampling reads the rows it
        gathers. Everything else (sampling, :meth:`add`, :meth:`add_episode`, pickling) is the same.
    :param storage_path: directory of the files with ``storage="disk"``; created if missing, and
        never deleted by the buffer. It must be empty or hold only the files of an earlier replay
        buffer (they are overwritten); anything else is refused with a ValueError. ``None`` (default):
        a fresh temp dir (``tempfile.mkdtemp``, so under ``$TMPDIR``, which should not be a RAM-backed
        tmpfs), removed when the buffer is garbage collected or at interpreter exit. A pickled disk
        buffer contains its data; unpickling puts it in a fresh temp dir next to the old directory
        (its parent, when that exists here), removed in the same way. Only for ``storage="disk"``.
    :param report_memory: log the size report at setup (logger ``sb3_raif.buffers``, INFO) and warn
        with :class:`ReplayBufferMemoryWarning` when the buffer will not fit in the available RAM
        (memory storage) or free disk space (disk storage); see :meth:`memory_report`
    :param replay_running_episodes: sample windows that reach into an env's unfinished episode, so
        a row can be replayed one step after it was stored (DreamerV3's online replay). ``False``
        samples only the rows of ended episodes, as the R-AIF authors' replay, which stores an
        episode once it has ended and been labelled
    """

    observations: np.ndarray | dict[str, np.ndarray]
    actions: np.ndarray
    rewards: np.ndarray
    is_first: np.ndarray
    is_terminal: np.ndarray
    is_last: np.ndarray
    extras: dict[str, np.ndarray]
    pos: np.ndarray  # type: ignore[assignment]
    full: np.ndarray  # type: ignore[assignment]

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        extra_keys: Sequence[str] | Mapping[str, float] = (),
        info_keys: Sequence[str] = (),
        storage: str = "memory",
        storage_path: str | os.PathLike | None = None,
        report_memory: bool = True,
        replay_running_episodes: bool = True,
    ):
        _check_arguments(buffer_size, observation_space, n_envs, optimize_memory_usage, storage, storage_path)
        super().__init__(buffer_size, observation_space, action_space, device, n_envs=n_envs)

        # Rows per env, as SB3's ReplayBuffer does.
        self.buffer_size = max(buffer_size // n_envs, 1)
        self.optimize_memory_usage = False
        self.handle_timeout_termination = handle_timeout_termination
        self.replay_running_episodes = bool(replay_running_episodes)
        self.extra_defaults = _extra_defaults(extra_keys)
        self.extra_keys: tuple[str, ...] = tuple(self.extra_defaults)
        if isinstance(info_keys, str):
            info_keys = (info_keys,)
        missing = [k for k in info_keys if k not in self.extra_defaults]
        if missing:
            raise ValueError(f"info_keys {missing} must also be registered in extra_keys {self.extra_keys}")
        self.info_keys: tuple[str, ...] = tuple(info_keys)

        # After all argument checks, so that a refused buffer leaves no directory behind.
        self._setup_storage(storage, storage_path)
        cap, n = self.buffer_size, self.n_envs
        self._is_dict_obs = isinstance(observation_space, spaces.Dict)
        if self._is_dict_obs:
            assert isinstance(self.obs_shape, dict)
            self.observations = {
                key: self._allocate(
                    (cap, n, *shape),
                    observation_space.spaces[key].dtype,  # type: ignore[index]
                    f"obs_{key}",
                )
                for key, shape in self.obs_shape.items()
            }
        else:
            self.observations = self._allocate((cap, n, *self.obs_shape), observation_space.dtype, "obs")
        self.actions = self._allocate((cap, n, self.action_dim), np.float32, "actions")
        self.rewards = self._allocate((cap, n), np.float32, "rewards")
        self.is_first = self._allocate((cap, n), np.bool_, "is_first")
        self.is_terminal = self._allocate((cap, n), np.bool_, "is_terminal")
        self.is_last = self._allocate((cap, n), np.bool_, "is_last")
        self.extras = {key: self._allocate((cap, n), np.float32, f"extra_{key}") for key in self.extra_keys}

        self.reset()
        if report_memory:
            self._report_memory()

    def __setstate__(self, state: dict[str, Any]) -> None:
        if "_rng" not in state:  # pickles from before the buffer had its own generator
            state = {**state, "_rng": np.random.default_rng(np.random.randint(0, 2**63 - 1, dtype=np.int64))}  # noqa: NPY002
        state.setdefault("_truncated_unreported", [])  # pickles from before truncations were reported
        state.setdefault("replay_running_episodes", True)  # and from before the switch
        super().__setstate__(state)

    def _obs_arrays(self) -> dict[str, np.ndarray]:
        """:return: the observation storage as a dict (single key for non-Dict spaces)."""
        if isinstance(self.observations, dict):
            return self.observations
        return {_SINGLE: self.observations}

    def _storage_arrays(self) -> list[np.ndarray]:
        return [
            *self._obs_arrays().values(),
            self.actions,
            self.rewards,
            self.is_first,
            self.is_terminal,
            self.is_last,
            *self.extras.values(),
        ]

    def memory_bytes(self) -> int:
        """:return: the number of bytes the storage arrays need once fully written."""
        return int(sum(arr.nbytes for arr in self._storage_arrays()))

    def reset(self) -> None:
        """Forget all stored rows (arrays are kept and overwritten later)."""
        n = self.n_envs
        # Absolute number of rows ever written per env; ring index of a row = its counter % capacity.
        # Working with these monotonic counters avoids all wrap-around special cases.
        self._rows_written = np.zeros(n, dtype=np.int64)
        # The sampler's own generator, drawn from numpy's global one (which SB3's set_random_seed
        # seeds before it builds the buffer): it is pickled with the buffer, so a resumed run
        # continues the same sequence of batches.
        self._rng = np.random.default_rng(np.random.randint(0, 2**63 - 1, dtype=np.int64))  # noqa: NPY002
        # Whether env i is inside an episode (False: its next add() starts one with an is_first row).
        self._in_episode = np.zeros(n, dtype=bool)
        # Counter of the first row of the current (or most recent) episode of each env.
        self._ep_start = np.zeros(n, dtype=np.int64)
        # Counter range [start, end) of the last finished episode per env, -1 when none yet.
        self._last_ep_start = np.full(n, -1, dtype=np.int64)
        self._last_ep_end = np.full(n, -1, dtype=np.int64)
        self.finished_episodes: list[tuple[int, np.ndarray]] = []
        # Episodes closed by truncate_last_trajectory(), reported with the next add()'s finished ones.
        self._truncated_unreported: list[tuple[int, np.ndarray]] = []
        self._update_positions()

    def _update_positions(self) -> None:
        # pos/full are derived views of the counters, kept as attributes for SB3-like introspection.
        self.pos = self._rows_written % self.buffer_size
        self.full = self._rows_written >= self.buffer_size

    def size_per_env(self) -> np.ndarray:
        """:return: number of rows currently stored for each env, shape ``(n_envs,)``."""
        return np.minimum(self._rows_written, self.buffer_size)

    def size(self) -> int:
        """:return: total number of rows stored, summed over envs."""
        return int(self.size_per_env().sum())

    def _check_env_index(self, env_index: int) -> int:
        if not isinstance(env_index, (int, np.integer)) or not 0 <= env_index < self.n_envs:
            raise ValueError(f"env_index must be an int in [0, {self.n_envs}), got {env_index!r}")
        return int(env_index)

    def _rows_of_counters(self, env_index: int, start: int, end: int) -> np.ndarray:
        """Ring indices of the rows with counters in ``[start, end)`` that are still stored."""
        oldest = max(0, int(self._rows_written[env_index]) - self.buffer_size)
        lo = max(start, oldest)
        return np.arange(lo, max(lo, end), dtype=np.int64) % self.buffer_size

    def _write_rows(
        self,
        env_index: int,
        obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        is_first: np.ndarray,
        is_terminal: np.ndarray,
        is_last: np.ndarray,
        extras: Mapping[str, np.ndarray] | None = None,
    ) -> np.ndarray:
        """Append ``L`` already validated rows (leading dim ``L``) to the ring of one env.

        :return: the absolute counters of the written rows, shape ``(L,)``
        """
        length = len(reward)
        start = int(self._rows_written[env_index])
        counters = start + np.arange(length, dtype=np.int64)
        if length > self.buffer_size:
            # Only the newest rows survive; writing the rest would produce duplicate indices.
            keep = slice(length - self.buffer_size, length)
            obs = {k: v[keep] for k, v in obs.items()}
            action, reward = action[keep], reward[keep]
            is_first, is_terminal, is_last = is_first[keep], is_terminal[keep], is_last[keep]
            extras = None if extras is None else {k: v[keep] for k, v in extras.items()}
            idx = counters[keep] % self.buffer_size
        else:
            idx = counters % self.buffer_size
        for key, arr in self._obs_arrays().items():
            arr[idx, env_index] = obs[key]
        self.actions[idx, env_index] = action
        self.rewards[idx, env_index] = reward
        self.is_first[idx, env_index] = is_first
        self.is_terminal[idx, env_index] = is_terminal
        self.is_last[idx, env_index] = is_last
        for key, arr in self.extras.items():
            # Always write every extra: a reused ring row must not keep the old episode's labels.
            if extras is not None and key in extras:
                arr[idx, env_index] = extras[key]
            else:
                arr[idx, env_index] = self.extra_defaults[key]
        self._rows_written[env_index] = start + length
        self._update_positions()
        return counters

    # ------------------------------------------------------------------ validation

    def _as_obs_batch(
        self, obs: np.ndarray | dict[str, np.ndarray], leading: int, what: str
    ) -> dict[str, np.ndarray]:
        """Validate observations with leading dim ``leading`` and return them as a dict of arrays."""
        if self._is_dict_obs:
            if not isinstance(obs, Mapping):
                raise ValueError(
                    f"{what}: expected a dict of arrays for a Dict observation space, got {type(obs)}"
                )
            expected_keys = set(self._obs_arrays())
            if set(obs.keys()) != expected_keys:
                raise ValueError(
                    f"{what}: observation keys {sorted(obs.keys())} != space keys {sorted(expected_keys)}"
                )
            items = {k: obs[k] for k in expected_keys}
        else:
            if isinstance(obs, Mapping):
                raise ValueError(f"{what}: got a dict observation for a non-Dict observation space")
            items = {_SINGLE: obs}
        out = {}
        for key, value in items.items():
            arr = np.asarray(value)
            storage = self._obs_arrays()[key]
            shape = storage.shape[2:]
            name = what if key == _SINGLE else f"{what}[{key!r}]"
            if arr.shape != (leading, *shape):
                # SB3 hands Discrete observations over as (n,) instead of (n, 1).
                if shape == (1,) and arr.shape == (leading,):
                    arr = arr.reshape(leading, 1)
                else:
                    raise ValueError(
                        f"{name}: expected shape {(leading, *shape)}, got {arr.shape}"
                        + (
                            " (images must be CHW, as VecTransposeImage delivers them)"
                            if len(shape) == 3
                            else ""
                        )
                    )
            if storage.dtype == np.uint8 and arr.dtype.kind == "f":
                # Casting [0, 1] floats to uint8 would silently destroy images.
                raise ValueError(f"{name}: uint8 observations expected, got dtype {arr.dtype}")
            out[key] = arr
        return out

    def _as_actions(self, action: np.ndarray, leading: int, what: str) -> np.ndarray:
        arr = np.asarray(action)
        if arr.size != leading * self.action_dim or (arr.ndim > 0 and arr.shape[0] != leading):
            raise ValueError(
                f"{what}: expected {leading} actions of dim {self.action_dim} "
                f"(action space {self.action_space}), got shape {arr.shape}"
            )
        # Same reshape as SB3's ReplayBuffer (handles Discrete (n,) and multi-dim Box actions).
        return arr.reshape(leading, self.action_dim).astype(np.float32)

    @staticmethod
    def _as_vector(value: Any, leading: int, what: str, dtype: Any) -> np.ndarray:
        arr = np.asarray(value)
        if arr.ndim == 0:
            arr = np.full(leading, arr)
        if arr.shape != (leading,):
            raise ValueError(f"{what}: expected shape ({leading},), got {arr.shape}")
        return arr.astype(dtype)

    # ------------------------------------------------------------------ writing

    def add(  # type: ignore[override]
        self,
        obs: np.ndarray | dict[str, np.ndarray],
        next_obs: np.ndarray | dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> list[tuple[int, np.ndarray]]:
        """Store one vectorised env step.

        For each env ``i``: when it is at an episode start, a row ``(obs[i], a=0, r=0, is_first)``
        is written first; then the row ``(next_obs[i], action[i], reward[i])`` with its flags.
        When ``done[i]``, ``next_obs[i]`` must be the episode's final observation: SB3's
        ``_store_transition`` already swaps ``infos[i]["terminal_observation"]`` into ``next_obs``,
        so this method reads ``next_obs`` and never the info dict for it (mid-episode ``obs[i]``
        equals the previous ``next_obs[i]`` and is not stored again).

        :param obs: observations before the step, leading dim ``n_envs`` (dict for Dict spaces)
        :param next_obs: observations after the step (terminal observation where done)
        :param action: actions taken, leading dim ``n_envs``
        :param reward: rewards, ``(n_envs,)``
        :param done: episode ended (termination or truncation), ``(n_envs,)``
        :param infos: one info dict per env; ``"TimeLimit.truncated"`` marks truncations
        :return: ``(env_index, row_indices)`` for each episode that ended in this call, after those
            that :meth:`truncate_last_trajectory` closed since the last ``add()`` (also kept in
            ``self.finished_episodes`` until the next ``add()``), so the caller can label them with
            :meth:`set_extra`
        """
        n = self.n_envs
        obs_d = self._as_obs_batch(obs, n, "obs")
        next_obs_d = self._as_obs_batch(next_obs, n, "next_obs")
        actions = self._as_actions(action, n, "action")
        rewards = self._as_vector(reward, n, "reward", np.float32)
        dones = self._as_vector(done, n, "done", bool)
        if len(infos) != n:
            raise ValueError(f"infos: expected {n} info dicts, got {len(infos)}")

        # A truncated episode is as finished as one that ended here: it is labelled with them.
        finished, self._truncated_unreported = self._truncated_unreported, []
        zero_action = np.zeros((1, self.action_dim), dtype=np.float32)
        false1 = np.zeros(1, dtype=bool)
        for i in range(n):
            if not self._in_episode[i]:
                self._ep_start[i] = self._rows_written[i]
                self._write_rows(
                    i,
                    {k: v[i : i + 1] for k, v in obs_d.items()},
                    zero_action,
                    np.zeros(1, dtype=np.float32),
                    np.ones(1, dtype=bool),
                    false1,
                    false1,
                )
                self._in_episode[i] = True
            truncated = bool(infos[i].get("TimeLimit.truncated", False)) and self.handle_timeout_termination
            terminal = bool(dones[i]) and not truncated
            # info_keys describe the observation the step reached, so they go on its row.
            info_extras = {
                key: np.array([float(infos[i].get(key, 0.0))], dtype=np.float32) for key in self.info_keys
            }
            self._write_rows(
                i,
                {k: v[i : i + 1] for k, v in next_obs_d.items()},
                actions[i : i + 1],
                rewards[i : i + 1],
                false1,
                np.array([terminal]),
                np.array([dones[i]]),
                info_extras,
            )
            if dones[i]:
                finished.append((i, self._finish_episode(i)))
        self.finished_episodes = finished
        return finished

    def _finish_episode(self, env_index: int) -> np.ndarray:
        """Record the current episode of ``env_index`` as ended; return its stored ring rows."""
        self._last_ep_start[env_index] = self._ep_start[env_index]
        self._last_ep_end[env_index] = self._rows_written[env_index]
        self._in_episode[env_index] = False
        rows = self.last_episode_rows(env_index)
        length = int(self._last_ep_end[env_index] - self._last_ep_start[env_index])
        if length > len(rows):
            warnings.warn(
                f"Episode of env {env_index} ({length} rows) "
                f"is longer than the per-env capacity ({self.buffer_size}); its first rows were overwritten",
                stacklevel=3,
            )
        return rows

    def add_episode(self, episode: Mapping[str, Any], env_index: int = 0) -> np.ndarray:
        """Write a whole episode, given in row format, to the ring of one env.

        Used to copy finished episodes into a second (e.g. positive) buffer and to load seed data.
        Keys: ``obs`` (array ``(L, *obs_shape)`` or dict of those), ``action`` ``(L, action_dim)``
        (``action[0]`` is conventionally zero), ``reward`` ``(L,)``, optional ``is_first``
        (default: only row 0), ``is_terminal`` (default: none), ``is_last`` (default: last row),
        and optionally each registered extra key ``(L,)`` (default: its fill value); this is the
        format :meth:`get_rows` returns. Episodes longer than the capacity keep their last rows.

        :param episode: the episode's rows
        :param env_index: which env's ring receives it; it must not be inside an unfinished episode
            written by :meth:`add` (the rows would interleave with it)
        :return: the ring row indices where the episode was stored (also reported by
            :meth:`last_episode_rows` for that env)
        """
        env_index = self._check_env_index(env_index)
        if self._in_episode[env_index]:
            raise ValueError(
                f"env {env_index} is in the middle of an episode written by add(); call "
                "truncate_last_trajectory() first or use another env_index"
            )
        missing = [k for k in ("obs", "action", "reward") if k not in episode]
        if missing:
            raise ValueError(f"episode is missing required keys {missing}")
        unknown = set(episode) - {
            "obs",
            "action",
            "reward",
            "is_first",
            "is_terminal",
            "is_last",
            *self.extra_keys,
        }
        if unknown:
            raise ValueError(
                f"episode has unknown keys {sorted(unknown)}; registered extras: {self.extra_keys}"
            )
        length = len(np.asarray(episode["reward"]).reshape(-1))
        if length < 1:
            raise ValueError("episode must have at least one row")
        obs_d = self._as_obs_batch(episode["obs"], length, "episode['obs']")
        actions = self._as_actions(episode["action"], length, "episode['action']")
        rewards = self._as_vector(episode["reward"], length, "episode['reward']", np.float32)
        default_first = np.zeros(length, dtype=bool)
        default_first[0] = True
        default_last = np.zeros(length, dtype=bool)
        default_last[-1] = True
        is_first = self._as_vector(
            episode.get("is_first", default_first), length, "episode['is_first']", bool
        )
        is_terminal = self._as_vector(
            episode.get("is_terminal", np.zeros(length, dtype=bool)), length, "episode['is_terminal']", bool
        )
        is_last = self._as_vector(episode.get("is_last", default_last), length, "episode['is_last']", bool)
        extras = {
            k: self._as_vector(episode[k], length, f"episode[{k!r}]", np.float32)
            for k in self.extra_keys
            if k in episode
        }
        self._ep_start[env_index] = self._rows_written[env_index]
        self._write_rows(env_index, obs_d, actions, rewards, is_first, is_terminal, is_last, extras)
        return self._finish_episode(env_index)

    def truncate_last_trajectory(self) -> list[tuple[int, np.ndarray]]:
        """Mark the unfinished episode of every env as ended (truncated, not terminal).

        Sets ``is_last`` on each such episode's newest row; the next :meth:`add` for that env starts
        a new episode with an ``is_first`` row and reports the truncated episodes first in its
        ``finished_episodes``, so they are labelled (and a success reaches M+) like any ended one.
        Maps SB3's ``load_replay_buffer(path, truncate_last_traj=True)``.

        :return: ``(env_index, row_indices)`` of the episodes that were truncated
        """
        truncated = []
        for i in np.flatnonzero(self._in_episode):
            i = int(i)
            newest = (int(self._rows_written[i]) - 1) % self.buffer_size
            self.is_last[newest, i] = True
            truncated.append((i, self._finish_episode(i)))
        self._truncated_unreported.extend(truncated)
        return truncated

    # ------------------------------------------------------------------ per-row access

    def _check_rows(self, env_index: int, rows: slice | Sequence[int] | np.ndarray) -> np.ndarray:
        """Validate ring row indices of one env and return them as an int64 array."""
        if isinstance(rows, slice):
            idx = np.arange(self.buffer_size, dtype=np.int64)[rows]
        else:
            idx = np.asarray(rows)
            if idx.ndim == 0:
                idx = idx.reshape(1)
            if idx.size == 0:
                idx = idx.astype(np.int64)
            if idx.ndim != 1 or idx.dtype.kind not in "iu":
                raise ValueError(
                    f"row indices must be a slice or a 1-d integer array, got {idx.dtype} {idx.shape}"
                )
            idx = idx.astype(np.int64)
        stored = int(self.size_per_env()[env_index])
        # Without wrap-around the stored rows are 0..stored-1; once full, every ring index is stored.
        if idx.size and (idx.min() < 0 or idx.max() >= stored):
            raise ValueError(
                f"row indices must lie in [0, {stored}) (rows stored for env {env_index}), "
                f"got range [{idx.min()}, {idx.max()}]"
            )
        return idx

    def last_episode_rows(self, env_index: int) -> np.ndarray:
        """Ring indices of the most recently finished episode of one env, oldest first.

        Computed from the episode's row counters, so rows overwritten since (or before, for an
        episode longer than the ring) are left out.

        :param env_index: env index
        :return: int64 array of ring row indices (empty when no episode has finished yet)
        """
        env_index = self._check_env_index(env_index)
        if self._last_ep_start[env_index] < 0:
            return np.zeros(0, dtype=np.int64)
        return self._rows_of_counters(
            env_index, int(self._last_ep_start[env_index]), int(self._last_ep_end[env_index])
        )

    def set_extra(
        self,
        env_index: int,
        rows: slice | Sequence[int] | np.ndarray,
        key: str,
        values: float | np.ndarray,
    ) -> None:
        """Write a registered extra field into stored rows (e.g. self-revision labels of an episode).

        :param env_index: env index
        :param rows: ring row indices (e.g. from :meth:`last_episode_rows`) or a slice of ring rows
        :param key: a name registered through ``extra_keys``
        :param values: scalar or array with one value per row
        """
        env_index = self._check_env_index(env_index)
        if key not in self.extras:
            raise KeyError(f"Unknown extra key {key!r}; registered: {self.extra_keys}")
        idx = self._check_rows(env_index, rows)
        vals = np.asarray(values, dtype=np.float32)
        if vals.ndim > 0 and vals.shape != idx.shape:
            raise ValueError(f"set_extra({key!r}): {vals.size} values for {idx.size} rows")
        self.extras[key][idx, env_index] = vals

    def get_extra(self, env_index: int, rows: slice | Sequence[int] | np.ndarray, key: str) -> np.ndarray:
        """:return: a copy of the extra field ``key`` at the given ring rows of one env."""
        env_index = self._check_env_index(env_index)
        if key not in self.extras:
            raise KeyError(f"Unknown extra key {key!r}; registered: {self.extra_keys}")
        return self.extras[key][self._check_rows(env_index, rows), env_index].copy()

    def get_rows(self, env_index: int, row_indices: slice | Sequence[int] | np.ndarray) -> dict[str, Any]:
        """Read rows of one env in the row format :meth:`add_episode` accepts.

        :param env_index: env index
        :param row_indices: ring row indices (e.g. from :meth:`last_episode_rows`)
        :return: dict with ``obs`` (array or dict of arrays), ``action``, ``reward``, ``is_first``,
            ``is_terminal``, ``is_last`` and every registered extra key; copies, leading dim ``L``
        """
        env_index = self._check_env_index(env_index)
        idx = self._check_rows(env_index, row_indices)
        obs = {k: v[idx, env_index] for k, v in self._obs_arrays().items()}
        out: dict[str, Any] = {
            "obs": obs if self._is_dict_obs else obs[_SINGLE],
            "action": self.actions[idx, env_index],
            "reward": self.rewards[idx, env_index],
            "is_first": self.is_first[idx, env_index],
            "is_terminal": self.is_terminal[idx, env_index],
            "is_last": self.is_last[idx, env_index],
        }
        for key, arr in self.extras.items():
            out[key] = arr[idx, env_index]
        return out  # fancy indexing already copied every array

    # ------------------------------------------------------------------ sampling

    def _check_seq_len(self, seq_len: int) -> int:
        if not isinstance(seq_len, (int, np.integer)) or seq_len < 1:
            raise ValueError(f"seq_len must be a positive int, got {seq_len!r}")
        if seq_len > self.buffer_size:
            raise ValueError(
                f"seq_len={seq_len} is larger than the per-env capacity {self.buffer_size} "
                f"(buffer_size // n_envs); no window can ever be sampled"
            )
        return int(seq_len)

    def valid_window_counts(self, seq_len: int) -> np.ndarray:
        """Number of valid windows of ``seq_len`` consecutive rows per env.

        A window lies within the stored rows of one env in chronological order; once the ring is
        full, chronological order starts at the write position, so no window crosses the seam
        between newest and oldest data. With ``replay_running_episodes=False`` the rows of an
        env's unfinished episode (its newest) are left out as well.

        :param seq_len: window length
        :return: int64 array ``(n_envs,)``
        """
        seq_len = self._check_seq_len(seq_len)
        return np.maximum(self._sampleable_rows() - seq_len + 1, 0)

    def _sampleable_rows(self) -> np.ndarray:
        """Per env, the stored rows a window may cover: from the oldest, in chronological order."""
        rows = self.size_per_env()
        if self.replay_running_episodes:
            return rows
        running = np.where(self._in_episode, self._rows_written - self._ep_start, 0)
        return np.maximum(rows - running, 0)

    def n_valid_windows(self, seq_len: int) -> int:
        """:return: total number of valid windows of ``seq_len`` rows over all envs."""
        return int(self.valid_window_counts(seq_len).sum())

    def sample_indices(
        self, batch_size: int, seq_len: int, rng: np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Draw windows uniformly over all valid (env, start) pairs.

        Uses the buffer's own generator (seeded from numpy's global one when the buffer was built,
        saved with the buffer) unless ``rng`` is given.

        :param batch_size: number of windows ``B``
        :param seq_len: window length ``T``
        :param rng: a generator to draw with instead, leaving the buffer's own stream (and so the
            training batches) untouched, e.g. for logging callbacks
        :return: env indices ``(B,)`` and ring row indices ``(B, T)``
        """
        if not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
            raise ValueError(f"batch_size must be a positive int, got {batch_size!r}")
        counts = self.valid_window_counts(seq_len)
        total = int(counts.sum())
        if total == 0:
            ended = (
                ""
                if self.replay_running_episodes
                else f", of ended episodes {self._sampleable_rows().tolist()} (replay_running_episodes=False)"
            )
            raise ValueError(
                f"No window of seq_len={seq_len} consecutive rows in one env yet: rows stored per env "
                f"{self.size_per_env().tolist()} (total {self.size()}){ended}, "
                f"need at least {seq_len} in one env"
            )
        # Uniform over the union of all envs' windows: draw a global window number, then map it to
        # (env, offset) through the cumulative counts.
        window = (self._rng if rng is None else rng).integers(0, total, size=batch_size)
        cum = np.cumsum(counts)
        env_inds = np.searchsorted(cum, window, side="right")
        offset = window - (cum[env_inds] - counts[env_inds])
        # Counter of the oldest stored row of each chosen env; counters are contiguous in time.
        oldest = np.maximum(self._rows_written[env_inds] - self.buffer_size, 0)
        counters = (oldest + offset)[:, None] + np.arange(seq_len)[None, :]
        return env_inds.astype(np.int64), counters % self.buffer_size

    def sample(  # type: ignore[override]
        self,
        batch_size: int,
        seq_len: int,
        env: VecNormalize | None = None,
        rng: np.random.Generator | None = None,
    ) -> SequenceSamples:
        """Sample ``batch_size`` windows of ``seq_len`` consecutive rows.

        Windows may cross episode boundaries (``is_first`` marks them); ``is_first`` is forced to 1
        at ``t = 0``.

        :param batch_size: ``B``
        :param seq_len: ``T``
        :param env: optional VecNormalize to normalise observations and rewards with
        :param rng: draw with this generator instead of the buffer's own (see :meth:`sample_indices`)
        :return: a :class:`SequenceSamples` of tensors on ``self.device``
        """
        env_inds, rows = self.sample_indices(batch_size, seq_len, rng)
        flat = rows * self.n_envs + env_inds[:, None]
        return self._get_samples(flat, env=env)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> SequenceSamples:  # type: ignore[override]
        """Gather rows given as flat indices ``row * n_envs + env_index`` of shape ``(B, T)``."""
        rows, env_inds = np.divmod(batch_inds, self.n_envs)
        obs = {k: v[rows, env_inds] for k, v in self._obs_arrays().items()}
        obs_out: Any = obs if self._is_dict_obs else obs[_SINGLE]
        obs_out = self._normalize_obs(obs_out, env)
        reward = self._normalize_reward(self.rewards[rows, env_inds], env)
        is_first = self.is_first[rows, env_inds].astype(np.float32)
        is_first[:, 0] = 1.0
        is_terminal = self.is_terminal[rows, env_inds].astype(np.float32)
        # Gathered arrays are fresh copies, so as_tensor (no second copy) is safe.
        if isinstance(obs_out, dict):
            obs_t: th.Tensor | dict[str, th.Tensor] = {
                k: self.to_torch(v, copy=False) for k, v in obs_out.items()
            }
        else:
            obs_t = self.to_torch(obs_out, copy=False)
        return SequenceSamples(
            obs=obs_t,
            action=self.to_torch(self.actions[rows, env_inds], copy=False),
            reward=self.to_torch(np.asarray(reward, dtype=np.float32), copy=False),
            cont=self.to_torch(1.0 - is_terminal, copy=False),
            is_first=self.to_torch(is_first, copy=False),
            is_terminal=self.to_torch(is_terminal, copy=False),
            is_last=self.to_torch(self.is_last[rows, env_inds].astype(np.float32), copy=False),
            extras={k: self.to_torch(v[rows, env_inds], copy=False) for k, v in self.extras.items()},
        )
