"""Short learning runs of RAIF on pixel mountain car, logging, and replay-buffer persistence."""

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import sb3_raif  # noqa: F401
from sb3_raif import RAIF
from sb3_raif.common.buffers import SequenceReplayBuffer

ENV_ID = "sb3_raif/PixelMountainCar-v0"


def image_loss(model, samples):
    with th.no_grad():
        _, _, metrics = model.policy.world_model.loss(samples)
    return metrics["world_model/image_loss"]


def test_smoke_learns_pixel_mountain_car(tmp_path):
    model = RAIF(
        "MultiCamPolicy",
        ENV_ID,
        preset="debug",
        learning_starts=200,
        train_ratio=8,
        buffer_size=10_000,
        seed=0,
        tensorboard_log=str(tmp_path),
    )
    untrained = copy.deepcopy(model.policy)
    model.learn(2000)
    assert model._n_updates_done == int(1800 * 8 / 32) + 1
    values = model.logger.name_to_value
    for key in (
        "world_model/image_loss",
        "world_model/reward_loss",
        "world_model/cont_loss",
        "world_model/kl_dyn",
        "world_model/kl_rep",
        "world_model/post_entropy",
        "world_model/grad_norm",
        "behavior/actor_loss",
        "behavior/critic_loss",
        "behavior/policy_entropy",
        "behavior/return_scale",
        "behavior/critic_grad_norm",
        "train/train_ratio",
    ):
        assert key in values and np.isfinite(values[key]), key
    assert abs(values["train/train_ratio"] - 8) < 0.5
    # The trained world model reconstructs replayed frames better than the untrained one.
    samples = model.replay_buffer.sample(8, 8)
    trained_loss = image_loss(model, samples)
    model.policy, original = untrained, model.policy
    assert trained_loss < 0.5 * image_loss(model, samples)
    model.policy = original
    assert list(tmp_path.glob("RAIF_1/events.out.tfevents.*")), "TensorBoard events written"


def test_replay_buffer_save_load(tmp_path):
    small = dict(preset="debug", learning_starts=64, train_ratio=8, seed=0, buffer_size=2_000)
    model = RAIF("MultiCamPolicy", ENV_ID, **small)
    model.learn(150)
    path = tmp_path / "buffer.pkl"
    model.save_replay_buffer(path)
    other = RAIF("MultiCamPolicy", ENV_ID, **small)
    other.load_replay_buffer(path, truncate_last_traj=True)
    assert isinstance(other.replay_buffer, SequenceReplayBuffer)
    assert other.replay_buffer.size() == model.replay_buffer.size()
    np.testing.assert_array_equal(other.replay_buffer.is_first, model.replay_buffer.is_first)
    # The running episode was closed: its latest row is now the last of an episode.
    env = 0
    last = (other.replay_buffer.pos[env] - 1) % other.replay_buffer.buffer_size
    assert other.replay_buffer.is_last[last, env]
    other.learn(20, reset_num_timesteps=False)
    with pytest.raises(TypeError, match="SequenceReplayBuffer"):
        bad = tmp_path / "bad.pkl"
        from stable_baselines3.common.save_util import save_to_pkl

        save_to_pkl(bad, {"not": "a buffer"})
        other.load_replay_buffer(bad)


@pytest.mark.slow
def test_image_loss_halves_on_a_fixed_batch():
    env = gym.make(ENV_ID)
    model = RAIF(
        "MultiCamPolicy", env, preset="tiny", learning_starts=64, seed=0, batch_size=8, buffer_size=5_000
    )
    model.learn(600)  # random actions fill the buffer; a few updates
    samples = model.replay_buffer.sample(8, 64)
    first = image_loss(model, samples)
    for _ in range(150):
        model.policy.train_world_model(samples)
    assert image_loss(model, samples) < 0.5 * first
