"""The terms of G over replayed rollouts: they add up to G, the model is left as it was."""

import numpy as np
import pytest
import torch as th

import sb3_raif
from sb3_raif import RAIF
from sb3_raif.diagnostics.objective_terms import head_fit, objective_terms, replay_diagnostics
from sb3_raif.report import main as report_main

ENV_ID = "sb3_raif/PixelMountainCar-v0"
DATA = "sb3_raif/mountain-car-expert-v0"
FAST = dict(preset="debug", batch_size=4, sequence_length=8, learning_starts=64, buffer_size=3_000, seed=0)


def _state(model):
    tensors = {f"policy.{k}": v.clone() for k, v in model.policy.state_dict().items()}
    for name in model.policy.optimizer_names():
        for key, value in getattr(model.policy, name).state_dict()["state"].items():
            tensors.update({f"{name}.{key}.{k}": v.clone() for k, v in value.items() if th.is_tensor(v)})
    return tensors


def test_terms_add_up_to_g_and_leave_the_model_alone(mountain_car_seed_data, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(mountain_car_seed_data))
    model = RAIF("MultiCamPolicy", ENV_ID, expert_data=DATA, **FAST)
    model.learn(80)  # a few updates: optimiser states and a return normaliser that has moved
    before = _state(model)
    stats = objective_terms(model, batches=3)
    assert set(stats) == {"reward", "similarity", "info_gain", "G"}
    # eq. 7: G = r + cos - ig_scale * IG, step by step, so the means add up and the IG term is <= 0
    assert sum(stats[k]["mean"] for k in ("reward", "similarity", "info_gain")) == pytest.approx(
        stats["G"]["mean"], abs=1e-5
    )
    assert stats["info_gain"]["mean"] <= 0.0
    assert stats["G"]["corr"] == pytest.approx(1.0)
    assert stats["G"]["scale"] >= 1.0  # PEMA's floor
    for row in stats.values():
        assert row["of_scale"] == pytest.approx(row["horizon_std"] / stats["G"]["scale"])
        assert all(np.isfinite(row[k]) for k in ("mean", "std", "horizon_std"))
    after = _state(model)
    assert before.keys() == after.keys()
    for name, value in before.items():
        assert th.equal(value, after[name]), name


def test_head_fit_compares_each_head_with_what_it_is_trained_on(mountain_car_seed_data, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(mountain_car_seed_data))
    model = RAIF("MultiCamPolicy", ENV_ID, expert_data=DATA, **FAST)
    model.learn(80)
    before = _state(model)
    fit = head_fit(model, batches=3)
    assert set(fit) == {"reward", "continue", "critic"}
    # Pixel mountain car pays -2 per agent step and 0 on the step that solves it; the expert's
    # episodes all end solved, so some replayed rows are terminal.
    assert -2.0 <= fit["reward"]["target_mean"] < -1.0
    assert fit["continue"]["terminal_rows"] >= 1
    assert 0.0 <= fit["continue"]["pred_at_terminal"] <= 1.0
    assert 0.0 < fit["continue"]["target_mean"] < 1.0
    for row in fit.values():
        assert row["rmse"] >= 0.0 and row["pred_std"] >= 0.0 and row["target_std"] >= 0.0
        # the RMSE is at least the gap between the means (and at most gap + both spreads)
        gap = abs(row["pred_mean"] - row["target_mean"])
        assert gap - 1e-6 <= row["rmse"] <= gap + row["pred_std"] + row["target_std"] + 1e-6
    after = _state(model)
    for name, value in before.items():
        assert th.equal(value, after[name]), name


def test_replay_diagnostics_is_both_from_one_replay(mountain_car_seed_data, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(mountain_car_seed_data))
    model = RAIF("MultiCamPolicy", ENV_ID, expert_data=DATA, **FAST)
    sampled = []
    sample_batch = model._sample_batch
    monkeypatch.setattr(model, "_sample_batch", lambda update: sampled.append(update) or sample_batch(update))
    terms, fit = replay_diagnostics(model, batches=2)
    assert sampled == [0, 1]  # one pass over the batches serves both tables
    assert set(terms) == {"reward", "similarity", "info_gain", "G"}
    assert set(fit) == {"reward", "continue", "critic"}


def test_the_dreamer_core_has_the_reward_only(mountain_car_seed_data, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(mountain_car_seed_data))
    model = sb3_raif.Dreamer("MultiCamPolicy", ENV_ID, expert_data=DATA, **FAST)
    stats = objective_terms(model, batches=1)
    assert set(stats) == {"reward", "G"}
    assert stats["reward"]["mean"] == pytest.approx(stats["G"]["mean"])


def test_clear_errors(mountain_car_seed_data, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(mountain_car_seed_data))
    with pytest.raises(ValueError, match="load_replay_buffer"):
        objective_terms(RAIF("MultiCamPolicy", ENV_ID, **FAST))
    with pytest.raises(ValueError, match="batches"):
        objective_terms(RAIF("MultiCamPolicy", ENV_ID, expert_data=DATA, **FAST), batches=0)


def test_the_command_reads_a_saved_agent_and_its_buffer(
    mountain_car_seed_data, monkeypatch, tmp_path, capsys
):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(mountain_car_seed_data))
    model = RAIF("MultiCamPolicy", ENV_ID, expert_data=DATA, **FAST)
    model.save(tmp_path / "agent.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    args = ["objective", str(tmp_path / "agent.zip"), ENV_ID, "--buffer", str(tmp_path / "buffer.pkl")]
    assert report_main([*args, "--batches", "2"]) == 0
    out = capsys.readouterr().out
    for term in ("| reward |", "| similarity |", "| info_gain |", "| G |", "return scale"):
        assert term in out
    for head in ("reward head on replayed rows", "continue head", "critic v(s_t)", "an episode"):
        assert head in out
    assert report_main([*args[:3], "--buffer", str(tmp_path / "missing.pkl")]) == 2
    assert "missing.pkl" in capsys.readouterr().err
    assert report_main(["objective", str(tmp_path / "agent.zip"), "NoSuchEnv-v9", "--buffer", "x"]) == 2
    assert "cannot make env" in capsys.readouterr().err
