"""Property and unit tests of the reusable wrappers, and image orientation on a known MuJoCo scene."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_raif.envs.rendering import FreeCamera
from sb3_raif.envs.wrappers import (
    ActionRepeat,
    CheckedAction,
    EpisodeSuccess,
    MultiCameraObservation,
    SparseReward,
    SuccessInfo,
    check_image_size,
)


class CountingEnv(gym.Env):
    """Reward i on the i-th step (1-based); terminates after ``end`` steps; success from ``success_at``."""

    observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = spaces.Box(-1, 1, (2,), np.float32)

    def __init__(self, end=10, success_at=()):
        self.end, self.success_at, self.t = end, set(success_at), 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.array([self.t], np.float32), float(self.t), self.t >= self.end, False, {}


@settings(max_examples=60, deadline=None)
@given(repeat=st.integers(1, 6), end=st.integers(1, 20), agent_steps=st.integers(1, 10))
def test_action_repeat_sums_rewards_and_stops_at_termination(repeat, end, agent_steps):
    env = ActionRepeat(CountingEnv(end=end), repeat)
    env.reset()
    t = 0
    for _ in range(agent_steps):
        obs, reward, terminated, _, _ = env.step(np.zeros(2, np.float32))
        executed = list(range(t + 1, min(t + repeat, end) + 1))
        assert reward == float(sum(executed))
        t = executed[-1]
        assert obs[0] == t
        assert terminated == (t >= end)
        if terminated:
            break


@settings(max_examples=40, deadline=None)
@given(success_at=st.sets(st.integers(1, 8)), repeat=st.integers(1, 4))
def test_sparse_reward_counts_success_steps(success_at, repeat):
    base = CountingEnv(end=8, success_at=success_at)
    env = SuccessInfo(base, lambda e, obs, info: int(obs[0]) in success_at)
    env = ActionRepeat(SparseReward(env, 0.0, -1.0), repeat)
    env.reset()
    total, steps = 0.0, 0
    done = False
    while not done:
        _, reward, done, _, info = env.step(np.zeros(2, np.float32))
        total += reward
        steps += 1
        assert info["is_success"] == (base.t in success_at)
    assert total == -(8 - len(success_at))


@settings(max_examples=60, deadline=None)
@given(
    success_at=st.sets(st.integers(1, 12)),
    repeat=st.integers(1, 3),
    episodes=st.integers(1, 3),
)
def test_episode_success_is_any_agent_step_success_and_resets(success_at, repeat, episodes):
    # Meta-World's case: the episode continues after success, so the last step need not succeed.
    base = CountingEnv(end=12)
    env = SuccessInfo(base, lambda e, obs, info: int(obs[0]) in success_at)
    env = EpisodeSuccess(ActionRepeat(env, repeat))
    for _ in range(episodes):
        _, info = env.reset()
        assert info["episode_success"] is False
        seen, done = [], False
        while not done:
            _, _, done, _, info = env.step(np.zeros(2, np.float32))
            seen.append(base.t in success_at)  # what the agent sees: the last inner step's flag
            assert info["episode_success"] == any(seen)
            assert info["is_success"] == seen[-1]


def test_episode_success_needs_success_info():
    env = EpisodeSuccess(CountingEnv())
    env.reset()
    with pytest.raises(KeyError, match="SuccessInfo"):
        env.step(np.zeros(2, np.float32))


def test_success_info_terminates_on_success_when_asked():
    env = SuccessInfo(CountingEnv(end=10), lambda e, obs, info: obs[0] >= 3, terminate_on_success=True)
    _, info = env.reset()
    assert info["is_success"] is False and info["state"].dtype == np.float32
    results = [env.step(np.zeros(2, np.float32)) for _ in range(3)]
    assert [r[2] for r in results] == [False, False, True]


def test_sparse_reward_needs_success_info():
    env = SparseReward(CountingEnv())
    env.reset()
    with pytest.raises(KeyError, match="SuccessInfo"):
        env.step(np.zeros(2, np.float32))


def test_checked_action_rejects_bad_actions():
    env = CheckedAction(CountingEnv())
    env.reset()
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0.0], np.float32))
    env.step([0.5, 0.5])  # lists are fine


@pytest.mark.parametrize("size", [0, 8, 50, 65])
def test_image_size_must_divide_by_16(size):
    with pytest.raises(ValueError, match="multiple of 16"):
        check_image_size(size)


SCENE = """
<mujoco>
  <visual><headlight ambient="0.6 0.6 0.6"/></visual>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1" rgba="0 1 0 1"/>
    <body name="mover" pos="1 0 0.3"><joint name="slide" type="slide" axis="0 0 1"/>
      <geom type="box" size="0.3 0.3 0.3" rgba="1 0 0 1"/></body>
    <camera name="fixed" pos="0 -4 1" xyaxes="1 0 0 0 0.2 1"/>
  </worldbody>
</mujoco>
"""


class SceneEnv(gym.Env):
    """A green floor, a red box at x=+1 that a slide joint can lift; looked at from -y."""

    observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self):
        self.model = mujoco.MjModel.from_xml_string(SCENE)
        self.data = mujoco.MjData(self.model)

    def reset(self, *, seed=None, options=None):
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.data.qpos[0] = float(action[0])
        mujoco.mj_forward(self.model, self.data)
        return np.zeros(1, np.float32), 0.0, False, False, {}


CAMERAS = {
    # azimuth 90 looks along +y, so +x is on the image's right and +z up.
    "free": FreeCamera(distance=4.0, azimuth=90.0, elevation=-15.0, lookat=(0.0, 0.0, 0.3)),
    "named": "fixed",
}


def _red(img):
    return (img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)


def _green(img):
    return (img[..., 1] > 100) & (img[..., 0] < 80) & (img[..., 2] < 80)


def test_images_are_upright_and_not_mirrored():
    env = MultiCameraObservation(SceneEnv(), CAMERAS, image_size=64)
    obs, _ = env.reset()
    for key, img in obs.items():
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8
        rows, cols = np.nonzero(_red(img))
        assert len(cols) > 10, key
        assert cols.mean() > 32, f"{key}: the box at +x should be on the right (mirrored image?)"
        assert _green(img[-4:]).mean() > 0.9, f"{key}: the floor should fill the bottom rows"
        assert _green(img[:4]).mean() < 0.1, f"{key}: the top rows should show no floor (upside down?)"
    env.close()


def test_images_change_when_the_scene_moves():
    env = MultiCameraObservation(SceneEnv(), CAMERAS, image_size=64)
    before, _ = env.reset()
    after = env.step(np.array([0.5], np.float32))[0]
    for key in CAMERAS:
        rows_before = np.nonzero(_red(before[key]))[0].mean()
        rows_after = np.nonzero(_red(after[key]))[0].mean()
        assert rows_after < rows_before - 1, f"{key}: the lifted box should move up in the image"
    env.close()


def test_unknown_camera_name_lists_the_model_cameras():
    with pytest.raises(ValueError, match=r"no camera named 'nope'.*\['fixed'\]"):
        MultiCameraObservation(SceneEnv(), {"a": "nope"})
    with pytest.raises(TypeError, match="FreeCamera"):
        MultiCameraObservation(SceneEnv(), {"a": 3})


def test_render_returns_cameras_side_by_side():
    env = MultiCameraObservation(SceneEnv(), CAMERAS, image_size=32, render_mode="rgb_array")
    env.reset()
    assert env.render().shape == (32, 64, 3)
