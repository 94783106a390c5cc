"""Pixel mountain car: the paper's reward, termination, time limit, picture and seeding."""

import gymnasium as gym
import numpy as np
import pytest

import sb3_raif  # noqa: F401
from sb3_raif.envs.mountain_car import BACKGROUND, FLAG, HILL, MountainCarRenderer

ENV_ID = "sb3_raif/PixelMountainCar-v0"
STATE_ID = "sb3_raif/PixelMountainCar-State-v0"


def run_episode(env, policy, seed=0):
    obs, info = env.reset(seed=seed)
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(info["state"]))
        total += reward
        steps += 1
        if terminated or truncated:
            return total, steps, terminated, truncated, info


def pump(state):
    # Energy pumping: push in the direction of motion (push right from rest).
    return np.array([1.0 if state[1] >= 0 else -1.0], np.float32)


def test_never_solving_policy_scores_minus_200():
    env = gym.make(ENV_ID)
    total, steps, terminated, truncated, info = run_episode(env, lambda s: np.zeros(1, np.float32))
    assert total == -200.0
    assert steps == 100 and truncated and not terminated and not info["is_success"]


def test_energy_pumping_solves_and_success_terminates():
    env = gym.make(ENV_ID)
    total, steps, terminated, truncated, info = run_episode(env, pump)
    assert terminated and info["is_success"] and info["state"][0] >= 0.45
    assert -200.0 < total <= -1.0
    # Every agent step but the last costs exactly 2 (two physics steps at -1); the last costs 0 or 1.
    assert total in (-2.0 * (steps - 1), -2.0 * (steps - 1) - 1.0)


def test_state_twin_has_same_dynamics_and_dense_reward():
    pixel, state = gym.make(ENV_ID), gym.make(STATE_ID)
    assert state.observation_space.shape == (2,)
    _, info_p = pixel.reset(seed=7)
    obs_s, info_s = state.reset(seed=7)
    np.testing.assert_array_equal(info_p["state"], obs_s)
    rng = np.random.default_rng(0)
    rewards = []
    for _ in range(30):
        action = rng.uniform(-1, 1, (1,)).astype(np.float32)
        _, _, _, _, info_p = pixel.step(action)
        obs_s, reward, _, _, info_s = state.step(action)
        np.testing.assert_array_equal(info_p["state"], obs_s)
        rewards.append(reward)
    # gymnasium's reward: -0.1 * a^2 per physics step, here summed over the repeat of 2.
    assert all(-0.2 <= r < 0 for r in rewards)
    total, _, terminated, _, info = run_episode(state, pump)
    assert terminated and info["is_success"] and total > 50  # the +100 goal bonus


def test_picture_is_upright_and_follows_the_car():
    painter = MountainCarRenderer(64)
    left, right = painter.render(-1.0), painter.render(0.3)
    for img in (left, right):
        assert (img[-1] == HILL).all(), "the ground fills the bottom row"
        assert (img[0] == BACKGROUND).all(), "the sky fills the top row"
        flag_cols = np.nonzero((img == FLAG).all(-1))[1]
        assert flag_cols.min() > 48, "the flag stands at the right (x = 0.45), not mirrored"

    def car_col(img):
        return np.nonzero((img == (255, 255, 255)).all(-1))[1].mean()

    assert car_col(left) < 16 < 40 < car_col(right)
    assert not np.array_equal(painter.render(-0.5), painter.render(-0.49))


def test_seeding_reproduces_observations():
    env = gym.make(ENV_ID)
    a, info_a = env.reset(seed=3)
    b, info_b = env.reset(seed=3)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(info_a["state"], info_b["state"])
    _, info_c = env.reset(seed=4)
    assert info_c["state"][0] != info_a["state"][0]


@pytest.mark.parametrize("size", [32, 128])
def test_image_size(size):
    env = gym.make(ENV_ID, image_size=size)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (size, size, 3) and env.observation_space.shape == (size, size, 3)


def test_bad_input_errors():
    with pytest.raises(ValueError, match="multiple of 16"):
        gym.make(ENV_ID, image_size=50)
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan], np.float32))
    with pytest.raises(ValueError, match=r"shape \(1,\)"):
        env.step(np.zeros(2, np.float32))


def test_rgb_array_render():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(env.render(), obs)
