"""RAIF(expert_data=...): seed datasets enter M (and M+) flagged, self-revised, and checked."""

import gymnasium as gym
import numpy as np
import pytest

import sb3_raif  # noqa: F401
from sb3_raif import RAIF

MC = "sb3_raif/PixelMountainCar-v0"
FAST = dict(preset="debug", learning_starts=64, train_ratio=8, buffer_size=5_000, seed=0)


@pytest.fixture
def dataset(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    from sb3_raif.experts.collect import collect_dataset

    collect_dataset(MC, "heuristic", 300, "test/mc-seed-v0", seed=0)
    return "test/mc-seed-v0"


def test_expert_episodes_enter_both_buffers_flagged_and_revised(dataset):
    model = RAIF("MultiCamPolicy", MC, expert_data=dataset, **FAST)
    buffer = model.replay_buffer
    episodes = buffer.positive_episodes
    assert episodes >= 2 and buffer.positive.size() == buffer.size()
    rows = buffer.last_episode_rows(0)
    assert (buffer.get_extra(0, rows[:-1], "is_expert") == 1).all()
    assert buffer.get_extra(0, rows, "is_success")[-1] == 1.0
    # Expert actions of a successful episode are refreshed fully; the goal state has rho = 1.
    np.testing.assert_array_equal(buffer.get_extra(0, rows[:-1], "refresh_weight"), 1.0)
    assert buffer.get_extra(0, rows, "rho")[-1] == 1.0 and buffer.get_extra(0, rows, "rho")[0] == 0.0
    assert buffer.is_first[rows[0], 0] and buffer.is_terminal[rows[-1], 0]
    # Images went in CHW like the VecEnv's; actions scaled to [-1, 1].
    assert buffer.observations.shape[2:] == (3, 64, 64)
    assert np.abs(buffer.actions[rows, 0]).max() <= 1.0
    # Learning continues from there; the agent's own episodes start after the seed data.
    model.learn(120)
    assert model.replay_buffer.size() > len(rows)


def test_mismatched_dataset_fails_clearly(dataset):
    env = gym.make("sb3_raif/MetaWorld-reach-v0")
    with pytest.raises(ValueError, match=r"(?i)observation|shape|key"):
        RAIF("MultiCamPolicy", env, expert_data=dataset, **FAST)


def test_unknown_dataset_lists_local_ones(dataset):
    with pytest.raises(FileNotFoundError, match="mc-seed"):
        RAIF("MultiCamPolicy", MC, expert_data="test/nope-v0", **FAST)


def test_seed_data_larger_than_the_buffer_warns(dataset):
    with pytest.warns(UserWarning, match=r"only its last 200 rows are kept \(raise buffer_size\)"):
        RAIF("MultiCamPolicy", MC, expert_data=dataset, **{**FAST, "buffer_size": 200})
