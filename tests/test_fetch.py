"""Fetch Reach and Push through the same wrappers: native sparse reward, goals, seeding."""

import gymnasium as gym
import numpy as np

import sb3_raif  # noqa: F401


def test_reach_sparse_reward_and_success():
    env = gym.make("sb3_raif/Fetch-Reach-v0")
    _, info = env.reset(seed=0)
    assert set(env.observation_space.spaces) == {"front", "top", "side"}
    # Drive the gripper to the goal with a proportional controller on the state.
    rewards, successes = [], []
    for _ in range(50):
        grip, goal = info["state"][:3], info["state"][-3:]
        action = np.append(np.clip((goal - grip) * 10, -1, 1), 0.0).astype(np.float32)
        _, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        successes.append(info["is_success"])
    assert truncated and not terminated
    assert any(successes)
    assert all((r == 0.0) == s for r, s in zip(rewards, successes))
    assert set(rewards) <= {0.0, -1.0}


def test_goals_vary_and_seed_reproduces():
    env = gym.make("sb3_raif/Fetch-Push-v0")
    obs_a, info_a = env.reset(seed=3)
    obs_b, info_b = env.reset(seed=3)
    np.testing.assert_array_equal(info_a["state"], info_b["state"])
    for key in obs_a:
        np.testing.assert_array_equal(obs_a[key], obs_b[key])
    goals = {tuple(np.round(env.reset()[1]["state"][-3:], 4)) for _ in range(3)}
    assert len(goals) > 1


def test_goal_marker_is_drawn():
    # The red goal marker moves with the goal: two different goals give different top views.
    env = gym.make("sb3_raif/Fetch-Reach-v0")
    a, info_a = env.reset(seed=1)
    b, info_b = env.reset(seed=2)
    assert not np.allclose(info_a["state"][-3:], info_b["state"][-3:])
    assert not np.array_equal(a["top"], b["top"])
