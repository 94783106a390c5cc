"""The goal-image diagnosis: CRSPP fitted alone on the seed data, the world model left alone."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import sb3_raif  # noqa: F401
from sb3_raif import RAIF
from sb3_raif.diagnostics.preference_fit import fit_preferences

ENV_ID = "sb3_raif/PixelMountainCar-v0"
FAST = dict(preset="debug", batch_size=4, sequence_length=8, learning_starts=64, buffer_size=3_000, seed=0)


def test_fitting_aligns_crspp_with_the_world_model_and_touches_nothing_else(
    mountain_car_seed_data, monkeypatch
):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(mountain_car_seed_data))
    model = RAIF("MultiCamPolicy", ENV_ID, expert_data="sb3_raif/mountain-car-expert-v0", **FAST)
    before = {k: v.clone() for k, v in model.policy.world_model.state_dict().items()}
    actor = {k: v.clone() for k, v in model.policy.behavior.state_dict().items()}
    crspp = {k: v.clone() for k, v in model.policy.crspp.state_dict().items()}
    history = fit_preferences(model, 150, log_every=50, log=lambda line: None)
    assert [row["update"] for row in history] == [50, 100, 150]
    # eq. 5's cosine on the positive steps rises (0.17 -> 0.43 with this seed); the classes of an
    # untrained world model's sampled posterior are mostly noise, so agreement stays near chance
    # here (a trained agent's rise from chance to half: docs/pictures.md)
    assert history[-1]["similarity"] > history[0]["similarity"] + 0.1
    assert 0.0 <= history[-1]["stoch_agreement"] <= 1.0
    for name, value in model.policy.world_model.state_dict().items():
        assert th.equal(value, before[name]), name
    for name, value in model.policy.behavior.state_dict().items():
        assert th.equal(value, actor[name]), name
    assert any(not th.equal(v, crspp[k]) for k, v in model.policy.crspp.state_dict().items())


def test_a_loaded_model_refills_its_mountain_car_seed_data(mountain_car_seed_data, monkeypatch, tmp_path):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(mountain_car_seed_data))
    model = RAIF("MultiCamPolicy", ENV_ID, expert_data="sb3_raif/mountain-car-expert-v0", **FAST)
    model.save(tmp_path / "agent.zip")
    loaded = RAIF.load(tmp_path / "agent.zip", env=gym.make(ENV_ID))
    assert loaded.replay_buffer.positive.size() == 0
    history = fit_preferences(loaded, 2)
    assert len(history) == 1 and np.isfinite(history[0]["similarity"])
    assert loaded.replay_buffer.positive.size() > 0


def test_clear_errors(mountain_car_seed_data, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(mountain_car_seed_data))
    with pytest.raises(ValueError, match="use_crspp=False"):
        fit_preferences(RAIF("MultiCamPolicy", ENV_ID, use_crspp=False, **FAST), 5)
    with pytest.raises(ValueError, match="without expert_data"):
        fit_preferences(RAIF("MultiCamPolicy", ENV_ID, **FAST), 5)
    model = RAIF("MultiCamPolicy", ENV_ID, expert_data="sb3_raif/mountain-car-expert-v0", **FAST)
    with pytest.raises(ValueError, match="updates"):
        fit_preferences(model, 0)
    with pytest.raises(ValueError, match="no window of 700 steps"):
        fit_preferences(model, 1, sequence_length=700)
