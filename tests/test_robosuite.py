"""robosuite Door and Lift: sparse reward on success states, seeding, cameras."""

import gymnasium as gym
import numpy as np
import pytest

import sb3_raif  # noqa: F401


@pytest.fixture(scope="module")
def lift():
    env = gym.make("sb3_raif/Robosuite-Lift-v0")
    yield env
    env.close()


def test_spaces_and_time_limit(lift):
    assert set(lift.observation_space.spaces) == {"birdview", "agentview", "sideview", "frontview"}
    assert lift.action_space.shape == (7,)
    assert lift.spec.max_episode_steps == 500


def test_reward_is_zero_until_success_then_one(lift):
    _, info = lift.reset(seed=0)
    for _ in range(3):
        _, reward, terminated, _, info = lift.step(np.zeros(7, np.float32))
        assert reward == 0.0 and not info["is_success"] and not terminated
    # Put the cube 15 cm above the table: Lift's success state. One 50 ms control step
    # lets it fall about 1 cm, so the next observation is still a success.
    rs = lift.unwrapped.robosuite_env
    joint = rs.cube.joints[0]
    qpos = rs.sim.data.get_joint_qpos(joint).copy()
    qpos[2] += 0.15
    rs.sim.data.set_joint_qpos(joint, qpos)
    rs.sim.forward()
    _, reward, terminated, _, info = lift.step(np.zeros(7, np.float32))
    assert info["is_success"] and reward == 1.0
    assert not terminated, "robosuite continues after success"


def test_seeding_reproduces_and_images_move(lift):
    obs_a, info_a = lift.reset(seed=11)
    obs_b, info_b = lift.reset(seed=11)
    np.testing.assert_array_equal(info_a["state"], info_b["state"])
    for key in obs_a:
        np.testing.assert_array_equal(obs_a[key], obs_b[key])
    _, info_c = lift.reset(seed=12)
    assert not np.array_equal(info_a["state"], info_c["state"])
    before, _ = lift.reset(seed=0)
    for _ in range(8):
        after, *_ = lift.step(np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0], np.float32))
    for key in before:
        assert np.abs(before[key].astype(int) - after[key]).mean() > 0.2, key


def test_door_success_state_gives_reward_one():
    env = gym.make("sb3_raif/Robosuite-Door-v0")
    env.reset(seed=0)
    rs = env.unwrapped.robosuite_env
    # Door's success: the hinge opened past 0.3 rad.
    rs.sim.data.qpos[rs.hinge_qpos_addr] = 0.6
    rs.sim.forward()
    _, reward, _, _, info = env.step(np.zeros(7, np.float32))
    assert info["is_success"] and reward == 1.0
    env.close()


def test_unknown_task():
    from sb3_raif.envs.robosuite import make_robosuite

    with pytest.raises(ValueError, match="valid tasks are: Door, Lift"):
        make_robosuite("Stack")


def test_scripted_lift_expert_lifts_the_cube():
    """Measured on 10 resets (seeds 100-109): lifted within 41-45 agent steps on 9, 107 on one."""
    from sb3_raif.experts import load_expert

    expert = load_expert("scripted", "sb3_raif/Robosuite-Lift-v0")
    env = gym.make("sb3_raif/Robosuite-Lift-State-v0")
    try:
        state, _ = env.reset(seed=7)
        lifted = False
        for _ in range(80):
            state, _, _, _, info = env.step(expert(state))
            lifted = lifted or bool(info["is_success"])
        assert lifted, "the cube was not lifted within 80 agent steps"
    finally:
        env.close()


def test_scripted_door_expert_opens_the_door():
    """Measured on 50 episodes (evaluation seeds 10,000 on): the door opened on all 50, within
    77-93 agent steps on 20 resets (seeds 100-119)."""
    from sb3_raif.envs.suites import SUITES
    from sb3_raif.experts import load_expert

    suite = SUITES["robosuite"]
    assert (suite.expert_of("Lift"), suite.expert_of("Door")) == ("scripted", "scripted")
    expert = load_expert("scripted", "sb3_raif/Robosuite-Door-v0")
    env = gym.make("sb3_raif/Robosuite-Door-State-v0")
    try:
        state, _ = env.reset(seed=3)
        opened_at = None
        for step in range(1, 121):
            state, _, _, _, info = env.step(expert(state))
            if info["is_success"]:
                opened_at = step
                break
        assert opened_at is not None, "the door did not open within 120 agent steps"
        assert opened_at > 40, "the latch must be released first: no door opens in a few steps"
    finally:
        env.close()


def test_a_task_without_a_scripted_expert_says_which_have_one():
    from sb3_raif.envs.robosuite import scripted_policy

    with pytest.raises(ValueError, match=r"'Stack' has no scripted expert; these have: Lift, Door"):
        scripted_policy("Stack")
