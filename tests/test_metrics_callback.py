"""EpisodeMetricsCallback with real SB3 algorithms: the CSV, the logged keys and their values."""

import csv
import json

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import sb3_raif  # noqa: F401
from sb3_raif.common.metrics import (
    average_cumulative_reward,
    relative_stability,
    success_rate,
)
from sb3_raif.common.metrics_callback import (
    CSV_COLUMNS,
    EpisodeMetricsCallback,
    default_offset,
    read_episodes_csv,
)
from sb3_raif.envs.suites import SUITES

MC_STATE = "sb3_raif/PixelMountainCar-State-v0"
KEYS = ("rollout/acr", "rollout/success_rate", "rollout/relative_stability")


def _progress(folder):
    with open(folder / "progress.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_default_offsets_come_from_the_suite():
    assert default_offset("sb3_raif/PixelMountainCar-v0") == default_offset(MC_STATE) == 1.1
    assert default_offset("sb3_raif/MetaWorld-push-State-v0") == 3.1
    assert default_offset("sb3_raif/Robosuite-Door-v0") == 1.0
    assert default_offset("sb3_raif/Fetch-Reach-v0") is None
    assert default_offset("Pendulum-v1") is None


def test_ppo_writes_csv_and_logs_the_three_keys(tmp_path):
    venv = make_vec_env(MC_STATE, n_envs=2, seed=0, monitor_dir=str(tmp_path / "monitor"))
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    callback = EpisodeMetricsCallback(tmp_path / "run" / "episodes.csv", window=4)
    model.learn(768, callback=callback)

    with open(tmp_path / "run" / "episodes.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == CSV_COLUMNS
        rows = list(reader)
    assert len(rows) == len(callback.episodes) >= 6  # 2 envs x 384 steps of <= 100-step episodes
    data = read_episodes_csv(tmp_path / "run" / "episodes.csv")
    np.testing.assert_array_equal(data["episode"], np.arange(len(rows)))
    assert set(data["env_index"]) == {0, 1}
    assert np.all(np.diff(data["env_steps"]) >= 0) and data["env_steps"][-1] <= model.num_timesteps
    assert np.all(data["wall_time"] >= 0) and np.all(np.diff(data["wall_time"]) >= 0)
    assert np.all((data["length"] == 100) | data["success"])  # an episode ends early only at the goal

    # Returns and lengths are Monitor's.
    monitor = []
    for i in range(2):
        with open(tmp_path / "monitor" / f"{i}.monitor.csv") as f:
            f.readline()  # Monitor's JSON header line
            monitor += [(float(r["r"]), int(r["l"]), i) for r in csv.DictReader(f)]
    for i in range(2):
        ours = [(r, n) for r, n, e in zip(data["return"], data["length"], data["env_index"]) if e == i]
        theirs = [(r, n) for r, n, e in monitor if e == i]
        np.testing.assert_allclose(ours, theirs[: len(ours)], rtol=1e-5)

    # The logged values are sb3_raif.common.metrics over the CSV's last episodes.
    last = _progress(tmp_path / "log")[-1]
    offset = SUITES["mountain_car"].rs_offset
    assert float(last["rollout/acr"]) == pytest.approx(average_cumulative_reward(data["return"], 4))
    assert float(last["rollout/success_rate"]) == pytest.approx(success_rate(data["success"], 4))
    assert float(last["rollout/relative_stability"]) == pytest.approx(
        relative_stability(data["return"], data["length"], offset, 4)
    )
    assert callback.metrics()["acr"] == pytest.approx(float(last["rollout/acr"]))
    meta = json.loads((tmp_path / "run" / "episodes.meta.json").read_text())
    assert meta == {"env_id": MC_STATE, "offset": offset, "window": 4, "algo": "PPO"}


class RawReturn(gym.Wrapper):
    """Puts the true episode return into the last info (to check the callback without Monitor)."""

    def reset(self, **kwargs):
        self.total = 0.0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.total += float(reward)
        if terminated or truncated:
            info["raw_return"] = self.total
        return obs, reward, terminated, truncated, info


class KeepRaw(EpisodeMetricsCallback):
    def _on_step(self):
        for done, info in zip(self.locals["dones"], self.locals["infos"]):
            if done:
                self.raw.append(info["raw_return"])
        return super()._on_step()


def test_sac_without_monitor_under_vecnormalize_uses_original_rewards(tmp_path):
    venv = VecNormalize(DummyVecEnv([lambda: RawReturn(gym.make(MC_STATE))]), gamma=0.99)
    model = SAC(
        "MlpPolicy",
        venv,
        learning_starts=100,
        batch_size=32,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": [16]},
    )
    callback = KeepRaw(tmp_path / "episodes.csv", offset=0.5)
    callback.raw = []
    model.learn(320, callback=callback)
    data = read_episodes_csv(tmp_path / "episodes.csv")
    assert len(data["return"]) >= 3 and np.all(data["length"] <= 100)
    np.testing.assert_allclose(data["return"], callback.raw, rtol=1e-5)  # not the normalised rewards
    assert callback.offset == 0.5


def test_offset_required_without_a_suite(tmp_path):
    model = PPO("MlpPolicy", "Pendulum-v1", n_steps=64, batch_size=64, device="cpu")
    with pytest.raises(
        ValueError, match=r"no default relative-stability offset for 'Pendulum-v1'.*pass offset"
    ):
        model.learn(64, callback=EpisodeMetricsCallback(tmp_path / "e.csv"))
    EpisodeMetricsCallback(tmp_path / "e.csv", offset=0.0)  # an explicit offset works


def test_resumes_an_existing_csv(tmp_path):
    path = tmp_path / "episodes.csv"
    model = PPO("MlpPolicy", MC_STATE, n_steps=200, batch_size=100, n_epochs=1, device="cpu", seed=1)
    model.learn(200, callback=EpisodeMetricsCallback(path))
    model.learn(200, callback=EpisodeMetricsCallback(path), reset_num_timesteps=False)
    data = read_episodes_csv(path)
    np.testing.assert_array_equal(data["episode"], np.arange(len(data["episode"])))
    assert len(data["episode"]) >= 4 and data["env_steps"][-1] <= 400
    assert np.all(np.diff(data["env_steps"]) > 0)


def test_warns_when_a_new_run_appends_to_an_old_runs_csv(tmp_path):
    path = tmp_path / "episodes.csv"
    model = PPO("MlpPolicy", MC_STATE, n_steps=200, batch_size=100, n_epochs=1, device="cpu", seed=1)
    model.learn(400, callback=EpisodeMetricsCallback(path))
    with pytest.warns(UserWarning, match="appended after an earlier run"):
        model.learn(200, callback=EpisodeMetricsCallback(path))  # reset_num_timesteps=True: from step 0
