"""gymnasium's and SB3's environment checkers on every registered id."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_raif  # noqa: F401
from sb3_raif.envs import METAWORLD_TASKS, pixel_env_ids, state_env_ids

ALL_IDS = pixel_env_ids() + state_env_ids()


def test_every_suite_is_registered():
    assert len(pixel_env_ids()) == 1 + len(METAWORLD_TASKS) + 2 + 2 == 19
    for env_id in ALL_IDS:
        assert env_id in gym.registry, env_id


@pytest.mark.parametrize("env_id", ALL_IDS)
def test_checkers(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        # Both checkers warn that they see a wrapped env; checking the wrapped env is the point.
        warnings.filterwarnings("ignore", message=".*is different from the unwrapped version.*")
        warnings.filterwarnings("ignore", message=".*wrapped.*")
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=True, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert info["is_success"] in (False, True)
    assert info["state"].dtype == np.float32 and info["state"].ndim == 1
    _, _, _, _, info = env.step(env.action_space.sample())
    assert "is_success" in info and "state" in info
    if "-State-" not in env_id:
        images = obs.values() if isinstance(obs, dict) else [obs]
        for image in images:
            assert image.dtype == np.uint8 and image.shape == (64, 64, 3)
    env.close()
