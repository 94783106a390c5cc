"""Tests for the episode-aware sequence replay buffer (sb3_raif.common.buffers).

Experience is produced by small counter envs run through SB3's real ``DummyVecEnv`` (auto-reset,
``terminal_observation``, ``TimeLimit.truncated``) and SB3's real
``OffPolicyAlgorithm._store_transition``, so the tests exercise the same call path as training.
Every observation carries ``k``, a per-env counter of emitted observations: since the buffer stores
each observation exactly once, consecutive rows of an env always differ by exactly 1 in ``k``,
which makes any window that crosses the ring seam or reads stale rows detectable.
"""

from __future__ import annotations

import pickle
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv, VecTransposeImage

from sb3_raif.common.buffers import SequenceReplayBuffer, SequenceSamples

ACTION_SPACE = spaces.Box(low=-1e7, high=1e7, shape=(2,), dtype=np.float32)


class CounterEnv(gym.Env):
    """Deterministic env whose observations encode (env_id, episode, t, k).

    :param env_id: id written into the observations
    :param ep_lengths: episode lengths (agent steps), used cyclically
    :param terminated: per episode (cyclic): True ends by termination, False by truncation
    :param kind: "vector" (float32 [env_id, ep, t, k]), "image" (HWC uint8 8x8x3) or "dict"
        (two HWC uint8 cameras plus a float32 state vector)
    """

    def __init__(self, env_id: int, ep_lengths: list[int], terminated: list[bool], kind: str = "vector"):
        self.env_id, self.ep_lengths, self.terminated, self.kind = env_id, ep_lengths, terminated, kind
        image = spaces.Box(0, 255, (8, 8, 3), np.uint8)
        vector = spaces.Box(-np.inf, np.inf, (4,), np.float32)
        if kind == "vector":
            self.observation_space = vector
        elif kind == "image":
            self.observation_space = image
        else:
            self.observation_space = spaces.Dict({"cam0": image, "cam1": image, "state": vector})
        self.action_space = ACTION_SPACE
        self.ep, self.t, self.k = -1, 0, -1

    def _obs(self) -> Any:
        vec = np.array([self.env_id, self.ep, self.t, self.k], dtype=np.float32)
        img = np.zeros((8, 8, 3), dtype=np.uint8)
        img[0, 0, 0], img[1, 0, 0], img[2, 0, 0] = self.k % 256, self.k // 256, self.t
        if self.kind == "vector":
            return vec
        if self.kind == "image":
            return img
        return {"cam0": img, "cam1": 255 - img, "state": vec}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self.ep, self.t, self.k = self.ep + 1, 0, self.k + 1
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict]:
        self.t, self.k = self.t + 1, self.k + 1
        length = self.ep_lengths[self.ep % len(self.ep_lengths)]
        end = self.t >= length
        term = end and self.terminated[self.ep % len(self.terminated)]
        # reward r_t = k of the observation arrived at, so rows can check reward alignment
        return self._obs(), float(self.k), term, end and not term, {}


def make_vec(ep_lengths: list[list[int]], terminated: list[list[bool]], kind: str = "vector") -> Any:
    fns = [
        (lambda i=i: CounterEnv(i, ep_lengths[i], terminated[i], kind))  # bind i now
        for i in range(len(ep_lengths))
    ]
    venv = DummyVecEnv(fns)
    return VecTransposeImage(venv) if kind != "vector" else venv


def make_buffer(venv: Any, capacity_per_env: int, **kwargs: Any) -> SequenceReplayBuffer:
    return SequenceReplayBuffer(
        capacity_per_env * venv.num_envs,
        venv.observation_space,
        venv.action_space,
        device="cpu",
        n_envs=venv.num_envs,
        **kwargs,
    )


def obs_k(obs: Any) -> np.ndarray:
    """Decode the counter k from a (batched) observation of any kind (numpy or torch)."""
    if isinstance(obs, dict):
        obs = obs["state"]
    obs = obs.cpu().numpy() if isinstance(obs, th.Tensor) else np.asarray(obs)
    if obs.shape[-1] == 4:  # vector
        return obs[..., 3].astype(np.int64)
    # CHW image after VecTransposeImage: k is in channel 0, rows 0 and 1 of column 0
    return obs[..., 0, 0, 0].astype(np.int64) + 256 * obs[..., 0, 1, 0].astype(np.int64)


class Driver:
    """Runs a VecEnv and stores every step through SB3's own ``_store_transition``."""

    def __init__(self, venv: Any, buffer: SequenceReplayBuffer):
        self.venv, self.buffer = venv, buffer
        # Duck-typed stand-in for the algorithm: _store_transition only needs these attributes.
        self.algo = SimpleNamespace(_vec_normalize_env=None, _last_obs=venv.reset())
        self.finished: list[tuple[int, np.ndarray]] = []

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            k = obs_k(self.algo._last_obs)
            # action a_t = [k of o_t, env id], so row t+1 must hold [k_{t+1} - 1, env]
            action = np.stack([k, np.arange(self.venv.num_envs)], axis=1).astype(np.float32)
            new_obs, reward, dones, infos = self.venv.step(action)
            # SB3's own code swaps infos["terminal_observation"] into next_obs before add()
            store = OffPolicyAlgorithm._store_transition
            store(self.algo, self.buffer, action, new_obs, reward, dones, infos)  # type: ignore[arg-type]
            self.finished.extend(self.buffer.finished_episodes)


def chrono_rows(buffer: SequenceReplayBuffer, env_index: int) -> np.ndarray:
    """Ring indices of one env's stored rows, oldest first, from the public pos/full arrays."""
    cap = buffer.buffer_size
    if buffer.full[env_index]:
        return (buffer.pos[env_index] + np.arange(cap)) % cap
    return np.arange(buffer.pos[env_index])


# ---------------------------------------------------------------------------- episode structure


def test_two_envs_episode_boundaries() -> None:
    # env 0: episodes of 2 steps, env 1: 3 steps; all terminate.
    venv = make_vec([[2], [3]], [[True], [True]])
    buf = make_buffer(venv, 20)
    drv = Driver(venv, buf)

    drv.step()
    # first add writes two rows per env (the reset obs and the next obs)
    assert buf.pos.tolist() == [2, 2] and buf.size() == 4
    assert buf.finished_episodes == []
    drv.step()
    # env 0 finished its first episode in this call
    assert [e for e, _ in buf.finished_episodes] == [0]
    np.testing.assert_array_equal(buf.finished_episodes[0][1], [0, 1, 2])
    np.testing.assert_array_equal(buf.last_episode_rows(0), [0, 1, 2])
    assert buf.last_episode_rows(1).size == 0
    drv.step()
    # env 0 started a new episode (two rows), env 1 finished: envs advance at different rates
    assert buf.pos.tolist() == [5, 4]
    assert [e for e, _ in buf.finished_episodes] == [1]
    np.testing.assert_array_equal(buf.last_episode_rows(1), [0, 1, 2, 3])
    drv.step(3)
    assert buf.pos.tolist() == [9, 8] and buf.size() == 17

    rows0 = buf.get_rows(0, np.arange(buf.pos[0]))
    np.testing.assert_array_equal(rows0["obs"][:, 3], np.arange(9))  # every obs exactly once
    np.testing.assert_array_equal(rows0["obs"][:, 2], [0, 1, 2, 0, 1, 2, 0, 1, 2])  # t within episode
    np.testing.assert_array_equal(rows0["is_first"], [1, 0, 0, 1, 0, 0, 1, 0, 0])
    np.testing.assert_array_equal(rows0["is_last"], [0, 0, 1, 0, 0, 1, 0, 0, 1])
    np.testing.assert_array_equal(rows0["is_terminal"], rows0["is_last"])
    rows1 = buf.get_rows(1, np.arange(buf.pos[1]))
    np.testing.assert_array_equal(rows1["obs"][:, 2], [0, 1, 2, 3, 0, 1, 2, 3])
    np.testing.assert_array_equal(rows1["is_first"], [1, 0, 0, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(rows1["is_last"], [0, 0, 0, 1, 0, 0, 0, 1])
    for rows, env_id in ((rows0, 0), (rows1, 1)):
        first = rows["is_first"]
        k = rows["obs"][:, 3]
        # first rows: zero action and reward; others: a_{t-1} (whose k is k_t - 1) and r_t (= k_t)
        np.testing.assert_array_equal(rows["action"][first], 0.0)
        np.testing.assert_array_equal(rows["reward"][first], 0.0)
        np.testing.assert_array_equal(rows["action"][~first, 0], k[~first] - 1)
        np.testing.assert_array_equal(rows["action"][~first, 1], env_id)
        np.testing.assert_array_equal(rows["reward"][~first], k[~first])
        assert rows["action"].dtype == np.float32 and rows["action"].shape[1] == 2


def test_terminal_vs_truncation() -> None:
    # env 0 terminates, env 1 is truncated by a time limit, both after 3 steps
    venv = make_vec([[3], [3]], [[True], [False]])
    buf = make_buffer(venv, 8)
    drv = Driver(venv, buf)
    drv.step(3)
    np.testing.assert_array_equal(buf.is_last[:4].T, [[0, 0, 0, 1], [0, 0, 0, 1]])
    np.testing.assert_array_equal(buf.is_terminal[:4].T, [[0, 0, 0, 1], [0, 0, 0, 0]])
    set_random_seed(0)
    s = buf.sample(32, 4)
    for b in range(32):
        env_id = int(s.obs[b, 0, 0])
        expected_cont = [1, 1, 1, 0] if env_id == 0 else [1, 1, 1, 1]  # cont stays 1 on truncation
        np.testing.assert_array_equal(s.cont[b].numpy(), expected_cont)
        np.testing.assert_array_equal(s.is_last[b].numpy(), [0, 0, 0, 1])
    th.testing.assert_close(s.cont, 1 - s.is_terminal)

    # handle_timeout_termination=False: like SB3, a truncation then counts as a terminal
    venv = make_vec([[3], [3]], [[True], [False]])
    buf = make_buffer(venv, 8, handle_timeout_termination=False)
    Driver(venv, buf).step(3)
    np.testing.assert_array_equal(buf.is_terminal[3], [1, 1])


def test_terminal_observation_stored() -> None:
    venv = make_vec([[2], [4]], [[True], [False]], kind="image")
    buf = make_buffer(venv, 10)
    drv = Driver(venv, buf)
    drv.step(2)
    # env 0 ended: the terminal obs (k=2) is the last row, the reset obs (k=3) is not stored yet
    np.testing.assert_array_equal(obs_k(buf.observations[: buf.pos[0], 0]), [0, 1, 2])
    assert buf.is_last[2, 0]
    drv.step(1)
    # the reset obs becomes the is_first row of the next episode, followed by its next obs
    np.testing.assert_array_equal(obs_k(buf.observations[: buf.pos[0], 0]), [0, 1, 2, 3, 4])
    assert buf.is_first[3, 0] and not buf.is_first[4, 0]
    drv.step(1)
    # truncated env 1: the terminal observation is stored too
    np.testing.assert_array_equal(obs_k(buf.observations[: buf.pos[1], 1]), [0, 1, 2, 3, 4])
    assert buf.is_last[4, 1] and not buf.is_terminal[4, 1]


# ---------------------------------------------------------------------------- ring wrap-around


@st.composite
def ring_cases(draw: st.DrawFn) -> dict[str, Any]:
    n_envs = draw(st.integers(1, 3))
    return {
        "n_envs": n_envs,
        "capacity": draw(st.integers(2, 30)),
        "ep_lengths": [draw(st.lists(st.integers(1, 12), min_size=1, max_size=4)) for _ in range(n_envs)],
        "terminated": [draw(st.lists(st.booleans(), min_size=1, max_size=3)) for _ in range(n_envs)],
        "n_steps": draw(st.integers(1, 60)),
        "seq_len_frac": draw(st.floats(0.0, 1.0)),
    }


@pytest.mark.filterwarnings("ignore:Episode of env")  # episodes longer than the ring are expected here
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=ring_cases())
def test_ring_wraparound_windows_are_contiguous(case: dict[str, Any]) -> None:
    venv = make_vec(case["ep_lengths"], case["terminated"])
    cap = case["capacity"]
    # a non-zero fill value shows whether reused rows keep stale labels
    buf = make_buffer(venv, cap, extra_keys={"rho": -1.0})
    drv = Driver(venv, buf)
    for _ in range(case["n_steps"]):
        drv.step()
        for env_index, rows in buf.finished_episodes:
            ep = buf.get_rows(env_index, rows)["obs"][:, 1]
            assert np.all(ep == ep[0])  # one episode only
            np.testing.assert_array_equal(rows, buf.last_episode_rows(env_index))
            buf.set_extra(env_index, rows, "rho", ep)  # label with the episode id

    for i in range(case["n_envs"]):
        rows = buf.get_rows(i, chrono_rows(buf, i))
        env_id, ep, t, k = rows["obs"].T.astype(np.int64)
        assert np.all(env_id == i)
        # the ring holds exactly the newest min(written, cap) observations, in order
        np.testing.assert_array_equal(np.diff(k), 1)
        assert len(k) == min(k[-1] + 1, cap)
        lengths = np.array([case["ep_lengths"][i][e % len(case["ep_lengths"][i])] for e in ep])
        term = np.array([case["terminated"][i][e % len(case["terminated"][i])] for e in ep])
        np.testing.assert_array_equal(rows["is_first"], t == 0)
        np.testing.assert_array_equal(rows["is_last"], t == lengths)
        np.testing.assert_array_equal(rows["is_terminal"], (t == lengths) & term)
        # rows of finished episodes carry their label, rows of the running episode the fill value
        done_ep = rows["is_last"][ep == ep[-1]].any()
        expected_rho = np.where((ep == ep[-1]) & ~done_ep, -1.0, ep)
        np.testing.assert_array_equal(rows["rho"], expected_rho)

    seq_len = 1 + int(case["seq_len_frac"] * (cap - 1))
    expected_windows = np.maximum(buf.size_per_env() - seq_len + 1, 0)
    np.testing.assert_array_equal(buf.valid_window_counts(seq_len), expected_windows)
    if expected_windows.sum() == 0:
        with pytest.raises(ValueError, match="No window"):
            buf.sample(4, seq_len)
        return
    s = buf.sample(64, seq_len)
    k = obs_k(s.obs)
    env_id = s.obs[..., 0].numpy()
    t = s.obs[..., 2].numpy()
    # temporally contiguous: never crosses the seam of a full ring, never reads stale rows
    assert np.all(np.diff(k, axis=1) == 1)
    assert np.all(env_id == env_id[:, :1])
    assert np.all(s.is_first[:, 0].numpy() == 1)
    np.testing.assert_array_equal(s.is_first[:, 1:].numpy(), t[:, 1:] == 0)
    # an episode starts exactly after the previous one ended
    np.testing.assert_array_equal(s.is_first[:, 1:].numpy(), s.is_last[:, :-1].numpy())
    th.testing.assert_close(s.cont, 1 - s.is_terminal)
    assert s.extras["rho"].shape == (64, seq_len)


def test_sampling_is_uniform_over_windows() -> None:
    venv = make_vec([[50], [50]], [[True], [True]])
    buf = make_buffer(venv, 40)
    drv = Driver(venv, buf)
    drv.step(10)  # 11 rows per env
    set_random_seed(1)
    env_inds, rows = buf.sample_indices(20000, 5)
    assert rows.shape == (20000, 5)
    # both envs have 7 windows each; every start 0..6 is drawn
    assert abs(np.mean(env_inds == 0) - 0.5) < 0.02
    assert set(rows[:, 0].tolist()) == set(range(7))
    counts = np.bincount(rows[:, 0], minlength=7) / 20000
    assert np.all(np.abs(counts - 1 / 7) < 0.02)


@settings(max_examples=30, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 9), min_size=2, max_size=2),
    capacity=st.integers(6, 30),
    steps=st.integers(1, 40),
    seq_len=st.integers(1, 5),
)
def test_without_running_episodes_only_ended_rows_are_sampled(
    lengths: list[int], capacity: int, steps: int, seq_len: int
) -> None:
    """``replay_running_episodes=False`` (the authors' replay): no window reaches a row of an
    episode that has not ended yet, and every window of the ended rows can still be drawn."""
    venv = make_vec([[lengths[0]], [lengths[1]]], [[True], [False]])
    buf = make_buffer(venv, capacity, replay_running_episodes=False)
    everything = make_buffer(venv, capacity)
    drv, drv_all = (
        Driver(venv, buf),
        Driver(make_vec([[lengths[0]], [lengths[1]]], [[True], [False]]), everything),
    )
    drv.step(steps)
    drv_all.step(steps)
    running = np.where(buf._in_episode, buf._rows_written - buf._ep_start, 0)
    np.testing.assert_array_equal(
        buf.valid_window_counts(seq_len),
        np.maximum(everything.size_per_env() - running - seq_len + 1, 0),
    )
    if buf.n_valid_windows(seq_len) == 0:
        with pytest.raises(ValueError, match="of ended episodes"):
            buf.sample_indices(4, seq_len)
        return
    env_inds, rows = buf.sample_indices(256, seq_len)
    for env, window in zip(env_inds, rows):
        if buf._in_episode[env]:
            counters = np.arange(buf._ep_start[env], buf._rows_written[env])
            assert not set((counters % buf.buffer_size).tolist()) & set(window.tolist())


# ---------------------------------------------------------------------------- dtypes and spaces


def test_uint8_images_kept() -> None:
    venv = make_vec([[3], [5]], [[True], [True]], kind="image")
    buf = make_buffer(venv, 16)
    assert buf.observations.dtype == np.uint8 and buf.observations.shape == (16, 2, 3, 8, 8)
    Driver(venv, buf).step(6)
    s = buf.sample(5, 4)
    assert isinstance(s, SequenceSamples)
    assert s.obs.dtype == th.uint8 and s.obs.shape == (5, 4, 3, 8, 8)
    assert s.action.shape == (5, 4, 2) and s.action.dtype == th.float32
    for name in ("reward", "cont", "is_first", "is_terminal", "is_last"):
        assert getattr(s, name).shape == (5, 4) and getattr(s, name).dtype == th.float32
    assert s.extras == {}
    assert np.all(np.diff(obs_k(s.obs), axis=1) == 1)


def test_dict_observation_space() -> None:
    venv = make_vec([[3], [4]], [[True], [False]], kind="dict")
    buf = make_buffer(venv, 12, extra_keys=("rho", "is_expert"))
    assert set(buf.observations) == {"cam0", "cam1", "state"}
    assert buf.observations["cam0"].dtype == np.uint8 and buf.observations["cam0"].shape == (12, 2, 3, 8, 8)
    assert buf.observations["state"].dtype == np.float32
    Driver(venv, buf).step(8)
    s = buf.sample(6, 5)
    assert isinstance(s.obs, dict) and set(s.obs) == {"cam0", "cam1", "state"}
    assert s.obs["cam0"].dtype == th.uint8 and s.obs["cam1"].shape == (6, 5, 3, 8, 8)
    assert s.obs["state"].dtype == th.float32 and s.obs["state"].shape == (6, 5, 4)
    # cameras and state come from the same rows
    np.testing.assert_array_equal(255 - s.obs["cam1"].numpy(), s.obs["cam0"].numpy())
    np.testing.assert_array_equal(obs_k(s.obs["cam0"]), s.obs["state"][..., 3].numpy())
    assert set(s.extras) == {"rho", "is_expert"}
    rows = buf.get_rows(1, buf.last_episode_rows(1))
    assert set(rows["obs"]) == {"cam0", "cam1", "state"} and rows["obs"]["cam0"].shape == (5, 3, 8, 8)


def test_discrete_spaces() -> None:
    buf = SequenceReplayBuffer(10, spaces.Discrete(5), spaces.Discrete(3), device="cpu", n_envs=2)
    buf.add(
        np.array([1, 2]), np.array([3, 4]), np.array([0, 2]), np.zeros(2), np.array([False, True]), [{}, {}]
    )
    rows = buf.get_rows(1, [0, 1])
    np.testing.assert_array_equal(rows["obs"][:, 0], [2, 4])
    np.testing.assert_array_equal(rows["action"][:, 0], [0, 2])
    assert buf.sample(2, 2).obs.shape == (2, 2, 1)


# ---------------------------------------------------------------------------- validation


def test_add_validation_errors() -> None:
    space = spaces.Box(0, 255, (3, 8, 8), np.uint8)
    buf = SequenceReplayBuffer(20, space, ACTION_SPACE, device="cpu", n_envs=2)
    good = np.zeros((2, 3, 8, 8), np.uint8)
    act, rew, done, infos = np.zeros((2, 2), np.float32), np.zeros(2), np.zeros(2, bool), [{}, {}]
    with pytest.raises(ValueError, match="CHW"):
        buf.add(np.zeros((2, 8, 8, 3), np.uint8), good, act, rew, done, infos)
    with pytest.raises(ValueError, match="uint8"):
        buf.add(good.astype(np.float32), good, act, rew, done, infos)
    with pytest.raises(ValueError, match="action"):
        buf.add(good, good, np.zeros((2, 3)), rew, done, infos)
    with pytest.raises(ValueError, match="reward"):
        buf.add(good, good, act, np.zeros(3), done, infos)
    with pytest.raises(ValueError, match="infos"):
        buf.add(good, good, act, rew, done, [{}])
    with pytest.raises(ValueError, match="dict"):
        buf.add({"a": good}, good, act, rew, done, infos)
    assert buf.size() == 0  # nothing was written by the failed calls

    dict_space = spaces.Dict({"cam0": space, "cam1": space})
    dbuf = SequenceReplayBuffer(20, dict_space, ACTION_SPACE, device="cpu", n_envs=2)
    with pytest.raises(ValueError, match="keys"):
        dbuf.add({"cam0": good}, {"cam0": good}, act, rew, done, infos)

    with pytest.raises(ValueError, match="optimize_memory_usage"):
        SequenceReplayBuffer(20, space, ACTION_SPACE, optimize_memory_usage=True)
    with pytest.raises(ValueError, match="reserved"):
        SequenceReplayBuffer(20, space, ACTION_SPACE, extra_keys=("reward",))


def test_sample_errors() -> None:
    venv = make_vec([[5], [5]], [[True], [True]])
    buf = make_buffer(venv, 10)
    with pytest.raises(ValueError, match="larger than the per-env capacity"):
        buf.sample(2, 11)
    with pytest.raises(ValueError, match=r"rows stored per env \[0, 0\].*need at least 4"):
        buf.sample(2, 4)
    drv = Driver(venv, buf)
    drv.step(1)  # 2 rows per env
    with pytest.raises(ValueError, match=r"\[2, 2\] \(total 4\)"):
        buf.sample(2, 4)
    drv.step(2)
    assert buf.n_valid_windows(4) == 2
    assert buf.sample(3, 4).reward.shape == (3, 4)
    with pytest.raises(ValueError, match="seq_len"):
        buf.sample(2, 0)
    with pytest.raises(ValueError, match="batch_size"):
        buf.sample(0, 2)


# ---------------------------------------------------------------------------- extras, episodes


def test_extras_set_get() -> None:
    venv = make_vec([[3], [6]], [[True], [True]])
    buf = make_buffer(venv, 10, extra_keys=("rho", "refresh_weight", "is_expert"))
    assert buf.extra_keys == ("rho", "refresh_weight", "is_expert")
    drv = Driver(venv, buf)
    drv.step(3)
    rows = buf.last_episode_rows(0)
    buf.set_extra(0, rows, "rho", np.array([0.0, 0.5, -0.25, 1.0]))
    buf.set_extra(0, slice(0, 2), "is_expert", 1.0)
    np.testing.assert_array_equal(buf.get_extra(0, rows, "rho"), [0.0, 0.5, -0.25, 1.0])
    np.testing.assert_array_equal(buf.get_extra(0, rows, "is_expert"), [1, 1, 0, 0])
    np.testing.assert_array_equal(buf.get_extra(1, slice(None, 4), "rho"), 0.0)  # untouched env
    with pytest.raises(KeyError):
        buf.set_extra(0, rows, "nope", 1.0)
    with pytest.raises(ValueError, match="rows stored"):
        buf.set_extra(0, [9], "rho", 1.0)  # row not written yet
    with pytest.raises(ValueError, match="values"):
        buf.set_extra(0, rows, "rho", np.ones(3))
    s = buf.sample(8, 4)
    assert set(s.extras) == {"rho", "refresh_weight", "is_expert"} and s.extras["rho"].dtype == th.float32


def _episode(length: int, start_k: int = 0, expert: float = 1.0) -> dict[str, np.ndarray]:
    k = start_k + np.arange(length)
    obs = np.stack([np.zeros(length), np.zeros(length), np.arange(length), k], axis=1).astype(np.float32)
    action = np.stack([k - 1, np.zeros(length)], axis=1).astype(np.float32)
    action[0] = 0
    reward = k.astype(np.float32)
    reward[0] = 0
    is_last = np.arange(length) == length - 1
    return {
        "obs": obs,
        "action": action,
        "reward": reward,
        "is_first": np.arange(length) == 0,
        "is_terminal": is_last.copy(),
        "is_last": is_last,
        "is_expert": np.full(length, expert, np.float32),
    }


def test_add_episode_get_rows_round_trip() -> None:
    obs_space = spaces.Box(-np.inf, np.inf, (4,), np.float32)
    kw = {"device": "cpu", "n_envs": 2, "extra_keys": ("rho", "is_expert")}
    m = SequenceReplayBuffer(20, obs_space, ACTION_SPACE, **kw)
    ep = _episode(6)
    rows = m.add_episode(ep, env_index=1)
    np.testing.assert_array_equal(rows, np.arange(6))
    np.testing.assert_array_equal(m.last_episode_rows(1), rows)
    back = m.get_rows(1, rows)
    assert set(back) == {"obs", "action", "reward", "is_first", "is_terminal", "is_last", "rho", "is_expert"}
    for key, value in ep.items():
        np.testing.assert_array_equal(back[key], value)
    np.testing.assert_array_equal(back["rho"], 0.0)  # missing extra -> fill value

    # copy into a second ("positive") buffer, as the dual buffer does, after wrapping its ring
    m_plus = SequenceReplayBuffer(16, obs_space, ACTION_SPACE, **kw)
    m_plus.add_episode(_episode(5, start_k=100), env_index=0)
    rows_plus = m_plus.add_episode(back, env_index=0)
    np.testing.assert_array_equal(rows_plus, [5, 6, 7, 0, 1, 2])  # wraps at capacity 8
    again = m_plus.get_rows(0, rows_plus)
    for key in back:
        np.testing.assert_array_equal(again[key], back[key])

    # defaults for the flags
    short = {k: ep[k] for k in ("obs", "action", "reward")}
    rows = m.add_episode(short, env_index=0)
    got = m.get_rows(0, rows)
    np.testing.assert_array_equal(got["is_first"], ep["is_first"])
    np.testing.assert_array_equal(got["is_last"], ep["is_last"])
    assert not got["is_terminal"].any()

    with pytest.raises(ValueError, match="unknown keys"):
        m.add_episode({**short, "bogus": np.zeros(6)})
    with pytest.raises(ValueError, match="missing"):
        m.add_episode({"obs": ep["obs"]})
    with pytest.raises(ValueError, match="shape"):
        m.add_episode({**short, "reward": np.zeros(5)})
    with pytest.warns(UserWarning, match="longer than the per-env capacity"):
        rows = m.add_episode(_episode(14), env_index=0)
    assert len(rows) == 10
    np.testing.assert_array_equal(m.get_rows(0, rows)["obs"][:, 3], np.arange(4, 14))  # tail kept


def test_add_episode_refuses_running_episode() -> None:
    venv = make_vec([[5], [5]], [[True], [True]])
    buf = make_buffer(venv, 20)
    Driver(venv, buf).step(2)
    with pytest.raises(ValueError, match="middle of an episode"):
        buf.add_episode(_episode(3), env_index=0)


def test_truncate_last_trajectory() -> None:
    venv = make_vec([[2], [5]], [[True], [True]])
    buf = make_buffer(venv, 20)
    drv = Driver(venv, buf)
    drv.step(2)  # env 0 just finished, env 1 is mid-episode (3 rows)
    truncated = buf.truncate_last_trajectory()
    assert [e for e, _ in truncated] == [1]
    np.testing.assert_array_equal(truncated[0][1], [0, 1, 2])
    assert buf.is_last[2, 1] and not buf.is_terminal[2, 1]
    np.testing.assert_array_equal(buf.last_episode_rows(1), [0, 1, 2])
    assert buf.truncate_last_trajectory() == []  # nothing left to truncate
    drv.step(1)
    # the next add reports the truncated episode as finished, so the caller labels it
    assert [e for e, _ in buf.finished_episodes] == [1]
    np.testing.assert_array_equal(buf.finished_episodes[0][1], [0, 1, 2])
    # env 1's next add starts a new episode: its obs (k=2, already stored) gets an is_first row
    assert buf.pos.tolist() == [5, 5]
    assert buf.is_first[3, 1] and obs_k(buf.observations[3, 1]) == 2
    set_random_seed(0)
    s = buf.sample(64, 2)
    env1 = s.obs[:, 0, 0] == 1
    assert env1.any()
    assert th.all(s.cont[env1] == 1)  # a truncated episode keeps cont = 1
    # the row after the truncated last row starts a new episode
    np.testing.assert_array_equal(s.is_first[env1, 1].numpy(), s.is_last[env1, 0].numpy())


# ---------------------------------------------------------------------------- persistence


def test_pickle_round_trip(tmp_path: Any) -> None:
    venv = make_vec([[3], [4]], [[True], [False]], kind="dict")
    buf = make_buffer(venv, 30, extra_keys=("rho",))
    drv = Driver(venv, buf)
    drv.step(7)
    buf.set_extra(0, buf.last_episode_rows(0), "rho", 0.5)

    clone = pickle.loads(pickle.dumps(buf))
    save_to_pkl(tmp_path / "buf.pkl", buf)
    loaded = load_from_pkl(tmp_path / "buf.pkl")
    for other in (clone, loaded):
        assert isinstance(other, SequenceReplayBuffer)
        np.testing.assert_array_equal(other.pos, buf.pos)
        for key in buf.observations:
            np.testing.assert_array_equal(other.observations[key], buf.observations[key])
        np.testing.assert_array_equal(other.extras["rho"], buf.extras["rho"])
        np.testing.assert_array_equal(other.last_episode_rows(0), buf.last_episode_rows(0))
    loaded.device = th.device("cpu")  # as OffPolicyAlgorithm.load_replay_buffer does
    # the loaded buffer continues the same episodes
    drv.buffer = loaded
    drv.step(5)
    # identical to a run that was never saved
    ref_venv = make_vec([[3], [4]], [[True], [False]], kind="dict")
    ref = make_buffer(ref_venv, 30, extra_keys=("rho",))
    ref_drv = Driver(ref_venv, ref)
    ref_drv.step(7)
    ref.set_extra(0, ref.last_episode_rows(0), "rho", 0.5)
    ref_drv.step(5)
    assert loaded.size() == ref.size() == 31
    np.testing.assert_array_equal(loaded.pos, ref.pos)
    for key in ref.observations:
        np.testing.assert_array_equal(loaded.observations[key], ref.observations[key])
    for name in ("actions", "rewards", "is_first", "is_terminal", "is_last"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(ref, name))
    np.testing.assert_array_equal(loaded.extras["rho"], ref.extras["rho"])
    s = loaded.sample(4, 6)
    assert s.obs["cam0"].device == th.device("cpu")
    assert np.all(np.diff(obs_k(s.obs["cam0"]), axis=1) == 1)


def test_memory_bytes_and_size() -> None:
    space = spaces.Dict({"cam0": spaces.Box(0, 255, (3, 8, 8), np.uint8), "s": spaces.Box(-1, 1, (4,))})
    buf = SequenceReplayBuffer(
        21, space, ACTION_SPACE, device="cpu", n_envs=2, extra_keys=("rho", "refresh_weight")
    )
    assert buf.buffer_size == 10  # 21 // 2 rows per env
    per_row = 3 * 8 * 8 * 1 + 4 * 4 + 2 * 4 + 4 + 3 * 1 + 2 * 4
    assert buf.memory_bytes() == 10 * 2 * per_row
    assert buf.size() == 0 and buf.n_valid_windows(1) == 0


def test_vecnormalize_hook() -> None:
    venv = make_vec([[4]], [[True]])
    buf = make_buffer(venv, 10)
    Driver(venv, buf).step(4)

    class Norm:  # stand-in for VecNormalize's two normalisation methods
        def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
            return (obs * 0).astype(np.float32)

        def normalize_reward(self, reward: np.ndarray) -> np.ndarray:
            return (reward * 0 + 7).astype(np.float32)

    s = buf.sample(3, 3, env=Norm())  # type: ignore[arg-type]
    assert th.all(s.obs == 0) and th.all(s.reward == 7)


def test_works_inside_an_sb3_off_policy_algorithm(tmp_path: Any) -> None:
    """SB3 builds the buffer with its usual kwargs and fills it through collect_rollouts."""
    from stable_baselines3 import SAC

    venv = make_vec([[3], [5]], [[True], [False]])
    model = SAC(
        "MlpPolicy",
        venv,
        buffer_size=40,
        learning_starts=10**6,  # never train: SAC's train() expects SB3's own sample format
        replay_buffer_class=SequenceReplayBuffer,
        replay_buffer_kwargs={"extra_keys": ("rho",)},
        policy_kwargs={"net_arch": [8]},
        device="cpu",
        seed=0,
    )
    model.learn(12)  # 6 steps per env
    buf = model.replay_buffer
    assert isinstance(buf, SequenceReplayBuffer) and buf.buffer_size == 20
    # env 0: episodes of 3 steps -> 2 episodes, 2 * 4 rows; env 1: 6 steps of one 5-step episode
    # and the first step of the next -> 6 + 2 rows
    assert buf.size_per_env().tolist() == [8, 8]
    for i in range(2):
        rows = buf.get_rows(i, chrono_rows(buf, i))
        np.testing.assert_array_equal(np.diff(rows["obs"][:, 3]), 1)
    model.save_replay_buffer(tmp_path / "rb.pkl")
    assert isinstance(load_from_pkl(tmp_path / "rb.pkl"), SequenceReplayBuffer)
