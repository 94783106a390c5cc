"""Meta-World: sparse reward, the scripted expert, goals, seeding, cameras and errors."""

import gymnasium as gym
import numpy as np
import pytest

import sb3_raif  # noqa: F401
from sb3_raif.envs import make_metaworld
from sb3_raif.envs.metaworld import scripted_policy
from sb3_raif.envs.rendering import FreeCamera

ENV_ID = "sb3_raif/MetaWorld-button-press-v0"


def test_never_solving_policy_scores_minus_480():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    total, steps = 0.0, 0
    truncated = terminated = False
    while not (terminated or truncated):
        _, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
        total += reward
        steps += 1
        assert not info["is_success"]
    assert total == -480.0 and steps == 160 and truncated and not terminated


def test_scripted_policy_solves_button_press_and_episode_continues():
    env = gym.make(ENV_ID)
    policy = scripted_policy("button-press")
    _, info = env.reset(seed=1)
    successes, rewards = [], []
    for _ in range(100):
        _, reward, terminated, truncated, info = env.step(policy.get_action(info["state"].astype(np.float64)))
        assert not terminated and not truncated, "Meta-World continues after success"
        successes.append(info["is_success"])
        rewards.append(reward)
    assert any(successes)
    first = successes.index(True)
    # Once the button stays pressed, every env step of the repeat is a success: reward 0.
    sustained = [r for i, r in enumerate(rewards) if i > first and successes[i] and successes[i - 1]]
    assert sustained and all(r == 0.0 for r in sustained)
    assert all(r == -3.0 for r in rewards[:first])


def test_goals_vary_per_reset_and_seed_reproduces():
    env = gym.make(ENV_ID)
    obs_a, info_a = env.reset(seed=5)
    goals = {tuple(np.round(env.reset()[1]["state"][-3:], 4)) for _ in range(4)}
    assert len(goals) > 1, "a new goal at every reset"
    obs_b, info_b = env.reset(seed=5)
    np.testing.assert_array_equal(info_a["state"], info_b["state"])
    for key in obs_a:
        np.testing.assert_array_equal(obs_a[key], obs_b[key])


def test_images_change_when_the_arm_moves():
    env = gym.make(ENV_ID)
    before, _ = env.reset(seed=0)
    for _ in range(10):
        after, *_ = env.step(np.array([1.0, -1.0, 1.0, 1.0], np.float32))
    for key in before:
        assert np.abs(before[key].astype(int) - after[key]).mean() > 0.5, key


def test_front_camera_is_upright():
    # cam0 looks horizontally at the table: the lower half holds the table, the upper half the room.
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=0)
    img = obs["cam0"].astype(float)
    # The wooden table top is reddish-brown: red clearly above blue.
    brown = (img[..., 0] - img[..., 2]) > 25
    assert brown[32:].mean() > 2 * brown[:32].mean()


def test_custom_cameras_and_any_task():
    env = make_metaworld(
        "shelf-place-v3",
        cameras={"top": FreeCamera(1.2, 270.0, -85.0, (0.0, 0.4, 0.35)), "corner": "corner"},
        image_size=32,
    )
    obs, info = env.reset(seed=0)
    assert set(obs) == {"top", "corner"} and obs["top"].shape == (32, 32, 3)


def test_bad_input_errors():
    with pytest.raises(ValueError, match=r"valid v3 tasks are: .*button-press"):
        make_metaworld("button-pres")
    with pytest.raises(ValueError, match="no camera named 'nope'"):
        make_metaworld("reach", cameras={"a": "nope"})
    with pytest.raises(ValueError, match="multiple of 16"):
        gym.make(ENV_ID, image_size=60)
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([0, np.nan, 0, 0], np.float32))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(np.zeros(3, np.float32))
