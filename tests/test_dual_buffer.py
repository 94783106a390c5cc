"""The dual replay (M and M+), episode labelling by the self-revision, and their persistence."""

from types import SimpleNamespace

import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl

from sb3_raif.common.dual_buffer import DualSequenceReplayBuffer
from sb3_raif.raif.callbacks import SelfRevisionCallback
from sb3_raif.raif.self_revision import label_episode, preference_rates

OBS = spaces.Box(0, 255, (3, 8, 8), np.uint8)
ACT = spaces.Box(-1, 1, (2,), np.float32)


def make_buffer(**kwargs):
    return DualSequenceReplayBuffer(200, OBS, ACT, device="cpu", positive_buffer_size=100, **kwargs)


def run_episode(buffer, length, success_steps=(), terminal=True, env=0):
    """Feed one episode through add() as SB3's _store_transition does; return its finished rows."""
    obs = np.zeros((1, *OBS.shape), np.uint8)
    finished = []
    for t in range(length):
        done = t == length - 1
        info = {"is_success": t in success_steps}
        if done and not terminal:
            info["TimeLimit.truncated"] = True
        nxt = np.full((1, *OBS.shape), t + 1, np.uint8)
        finished = buffer.add(obs, nxt, np.zeros((1, 2), np.float32), np.zeros(1), np.array([done]), [info])
        obs = nxt
    assert len(finished) == 1
    return finished[0][1]


def test_an_episode_closed_by_truncation_is_labelled_and_reaches_the_positive_buffer():
    """learn() and load_replay_buffer() close the running episode (truncate_last_trajectory): the
    next add() reports it with the episodes that ended there, so the self-revision labels it and a
    success in it reaches M+ (on Meta-World an episode goes on after its success)."""
    buffer = make_buffer()
    obs = np.zeros((1, *OBS.shape), np.uint8)
    for t in range(4):
        nxt = np.full((1, *OBS.shape), t + 1, np.uint8)
        buffer.add(
            obs, nxt, np.zeros((1, 2), np.float32), np.zeros(1), np.array([False]), [{"is_success": t == 2}]
        )
        obs = nxt
    (env, rows), *others = buffer.truncate_last_trajectory()
    assert env == 0 and not others and len(rows) == 5
    buffer.add(obs, obs + 1, np.zeros((1, 2), np.float32), np.zeros(1), np.array([False]), [{}])
    revision = SelfRevisionCallback()
    revision.model = SimpleNamespace(replay_buffer=buffer)
    revision.on_rollout_end()
    assert revision.episodes == revision.successful_episodes == 1
    assert buffer.positive_episodes == 1
    rho, weight = preference_rates(np.zeros(4, bool), np.array([0, 0, 1, 0], bool))
    np.testing.assert_allclose(buffer.get_extra(0, rows, "rho"), np.append(rho, weight[-1]))
    np.testing.assert_allclose(buffer.get_extra(0, rows, "refresh_weight"), np.append(weight, 0.0))
    revision.on_rollout_end()
    assert revision.episodes == 1, "labelled once"


def test_success_flags_are_recorded_on_the_reached_row():
    buffer = make_buffer()
    rows = run_episode(buffer, 5, success_steps=(4,))
    assert len(rows) == 6
    np.testing.assert_array_equal(buffer.get_extra(0, rows, "is_success"), [0, 0, 0, 0, 0, 1])


def test_label_episode_matches_algorithm_1_and_extends_to_the_final_row():
    buffer = make_buffer()
    rows = run_episode(buffer, 5, success_steps=(4,))
    assert label_episode(buffer, 0, rows)
    rho, weight = preference_rates(np.zeros(5, bool), np.array([0, 0, 0, 0, 1], bool))
    np.testing.assert_allclose(buffer.get_extra(0, rows, "rho"), np.append(rho, weight[-1]))
    np.testing.assert_allclose(buffer.get_extra(0, rows, "refresh_weight"), np.append(weight, 0.0))
    assert buffer.get_extra(0, rows, "rho")[-1] == 1.0, "the goal state itself is preferred"
    failed = run_episode(buffer, 4, terminal=False)
    assert not label_episode(buffer, 0, failed)
    rho_f = buffer.get_extra(0, failed, "rho")
    np.testing.assert_allclose(rho_f[:-1], preference_rates(np.zeros(4, bool), np.zeros(4, bool))[0])
    assert rho_f[-1] == -1.0 and (rho_f[1:] < 0).all()


def test_stored_labels_of_a_failed_and_a_successful_episode_value_by_value():
    """Algorithm 1 over the stored rows o_0 .. o_T (alpha 0.4, beta 0.3): a failed episode's final
    observation gets -1, o_{T-1} gets -beta, o_t gets -beta ** (T - t); o_0 is neutral."""
    buffer = make_buffer()
    failed = run_episode(buffer, 4)  # rows o_0 .. o_4
    assert not label_episode(buffer, 0, failed)
    np.testing.assert_allclose(
        buffer.get_extra(0, failed, "rho"), [0.0, -0.027, -0.09, -0.3, -1.0], rtol=0, atol=1e-7
    )
    np.testing.assert_array_equal(buffer.get_extra(0, failed, "refresh_weight"), [0.0] * 5)
    # Success reached by the last step: o_5 is the goal (1), each earlier state alpha times less;
    # the refresh weight of a_t is the rate of the state it reached, and o_5 takes no action.
    success = run_episode(buffer, 5, success_steps=(4,))  # rows o_0 .. o_5
    assert label_episode(buffer, 0, success)
    np.testing.assert_allclose(
        buffer.get_extra(0, success, "rho"), [0.0, 0.0256, 0.064, 0.16, 0.4, 1.0], rtol=0, atol=1e-7
    )
    np.testing.assert_allclose(
        buffer.get_extra(0, success, "refresh_weight"),
        [0.0256, 0.064, 0.16, 0.4, 1.0, 0.0],
        rtol=0,
        atol=1e-7,
    )


def test_positive_copies_keep_labels_and_alternation_is_half_once_filled():
    buffer = make_buffer()
    batch, seq = 2, 4
    rows = run_episode(buffer, 5, success_steps=(4,))
    label_episode(buffer, 0, rows)
    buffer.add_positive(0, rows)
    assert buffer.positive.size() == 6 and buffer.positive_episodes == 1
    assert not buffer.positive_ready(batch, seq), "M+ needs B x T rows first"
    sources = [buffer.sample_alternating(i, batch, seq)[1] for i in range(10)]
    assert not any(sources), "until M+ is filled every batch comes from M"
    rows2 = run_episode(buffer, 5, success_steps=(3, 4))
    label_episode(buffer, 0, rows2)
    buffer.add_positive(0, rows2)
    assert buffer.positive_ready(batch, seq)
    sources = [buffer.sample_alternating(i, batch, seq)[1] for i in range(100)]
    assert sum(sources) == 50
    samples, from_positive = buffer.sample_alternating(1, batch, seq)
    assert from_positive and (samples.extras["rho"] >= 0).all()
    np.testing.assert_allclose(
        buffer.positive.get_extra(0, np.arange(6), "rho"), buffer.get_extra(0, rows, "rho")
    )


def test_flags_survive_save_and_load(tmp_path):
    buffer = make_buffer()
    rows = run_episode(buffer, 5, success_steps=(4,))
    label_episode(buffer, 0, rows)
    buffer.add_positive(0, rows)
    save_to_pkl(tmp_path / "b.pkl", buffer)
    loaded = load_from_pkl(tmp_path / "b.pkl")
    for key in ("rho", "refresh_weight", "is_success", "is_expert"):
        np.testing.assert_array_equal(loaded.extras[key], buffer.extras[key])
        np.testing.assert_array_equal(loaded.positive.extras[key], buffer.positive.extras[key])
    loaded.device = "cpu"
    assert loaded.positive.device == loaded.device


def test_info_keys_must_be_extras():
    from sb3_raif.common.buffers import SequenceReplayBuffer

    with pytest.raises(ValueError, match="info_keys"):
        SequenceReplayBuffer(10, OBS, ACT, info_keys=("is_success",))
