"""Reliability: repeated learn(), resume from a checkpoint, atomic saves, clear load errors."""

import gc
import json
import subprocess
import sys
import weakref
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.logger import configure

import sb3_raif  # noqa: F401
from sb3_raif import RAIF
from sb3_raif.common.checkpoints import KeepLastCheckpoints, latest_checkpoint, list_checkpoints

ENV_ID = "sb3_raif/PixelMountainCar-v0"
# One update per 4 x 8 / 32 = 1 env step after learning_starts: updates owed after S steps are
# S - 64 + 1.
FAST = dict(preset="debug", learning_starts=64, train_ratio=32, buffer_size=3_000, seed=0)


def make(**kwargs):
    model = RAIF("MultiCamPolicy", ENV_ID, **{**FAST, **kwargs})
    model.set_logger(configure(None, ["csv"]))
    return model


# ------------------------------------------------------------------ repeated learn()
def test_a_second_learn_trains_at_the_train_ratio_from_its_own_start():
    model = make()
    model.learn(100)
    first = model._n_updates_done
    assert first == 100 - 64 + 1
    model.learn(100)  # SB3's default reset_num_timesteps=True
    assert model.num_timesteps == 100
    assert model._n_updates_done == 2 * first, "the second learn() owes the same updates"


def test_learn_without_reset_continues_the_schedule():
    split = make()
    split.learn(100)
    split.learn(100, reset_num_timesteps=False)
    assert split.num_timesteps == 200
    assert split._n_updates_done == 200 - 64 + 1, "the same updates as one learn(200)"


def test_a_new_learn_closes_the_running_episodes_in_the_buffer():
    model = make()
    model.learn(130)  # mid-episode: mountain car episodes last 100 steps
    assert model.replay_buffer._in_episode.any()
    model.learn(10)
    buffer = model.replay_buffer
    rows = buffer.get_rows(0, np.arange(buffer.size_per_env()[0]))
    first = np.flatnonzero(rows["is_first"])
    # Every episode start follows an episode end: the reset of the env is a boundary in replay.
    assert rows["is_last"][first[1:] - 1].all()


def test_load_then_learn_trains(tmp_path):
    model = make()
    model.learn(100)
    model.save(tmp_path / "m")
    model.save_replay_buffer(tmp_path / "b")
    loaded = RAIF.load(tmp_path / "m", env=gym.make(ENV_ID))
    loaded.set_logger(configure(None, ["csv"]))
    loaded.load_replay_buffer(tmp_path / "b")
    before = loaded._n_updates_done
    loaded.learn(100)
    assert loaded._n_updates_done - before == 100 - 64 + 1
    again = RAIF.load(tmp_path / "m", env=gym.make(ENV_ID))
    again.set_logger(configure(None, ["csv"]))
    again.load_replay_buffer(tmp_path / "b")
    again.learn(50, reset_num_timesteps=False)
    assert again.num_timesteps == 150
    assert again._n_updates_done == 150 - 64 + 1


# ------------------------------------------------------------------ resume state, fresh process
def _state(model) -> dict:
    """Every counter and state a resume must continue, as JSON-able values."""
    policy = model.policy
    normalizer = policy.behavior.return_normalizer.state_dict()
    optimizers = {}
    for name in policy.optimizer_names():
        opt = getattr(policy, name)
        states = list(opt.state_dict()["state"].values())
        optimizers[name] = [
            float(sum(float(s["step"]) for s in states)),
            float(sum(float(s["exp_avg"].abs().sum()) for s in states)),
            float(sum(float(s["exp_avg_sq"].sum()) for s in states)),
        ]
    buffer = model.replay_buffer
    return {
        "num_timesteps": model.num_timesteps,
        "n_updates_done": model._n_updates_done,
        "schedule_updates": model._schedule_updates,
        "next_alternation_from_positive": model._n_updates_done % 2 == 1,
        "normalizer": {k: v.tolist() for k, v in normalizer.items()},
        "slow_critic": float(sum(p.double().sum() for p in policy.behavior.critic.slow.parameters())),
        "optimizers": optimizers,
        "buffer_rng": json.loads(json.dumps(buffer._rng.bit_generator.state)),
        "positive_rng": json.loads(json.dumps(buffer.positive._rng.bit_generator.state)),
        "rows": [int(buffer.size()), int(buffer.positive.size())],
        "labels": [float(buffer.extras["rho"].sum()), float(buffer.positive.extras["rho"].sum())],
        "next_batch": buffer._rng.integers(0, 10**9, size=4).tolist(),
    }


_LOAD_SCRIPT = """
import json, sys
import gymnasium as gym
import sb3_raif
from sb3_raif import RAIF
sys.path.insert(0, sys.argv[3])
from test_resume import _state
model = RAIF.load(sys.argv[1], env=gym.make("sb3_raif/PixelMountainCar-v0"))
model.load_replay_buffer(sys.argv[2], truncate_last_traj=False)
print(json.dumps(_state(model)))
"""


def test_save_and_load_keep_every_counter_and_state_in_a_fresh_process(tmp_path, pumping_env):
    # the expert solves every episode, so M+ fills whatever the agent learns: a quarter of FAST's updates
    model = RAIF("MultiCamPolicy", pumping_env(), **{**FAST, "buffer_size": 6000, "train_ratio": 8})
    model.set_logger(configure(None, ["csv"]))
    model.learn(450)  # several successful episodes: M+ fills and is sampled
    assert model.replay_buffer.positive.size() > 0
    model.save(tmp_path / "m.zip")
    model.save_replay_buffer(tmp_path / "b.pkl")
    expected = _state(model)
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            _LOAD_SCRIPT,
            str(tmp_path / "m.zip"),
            str(tmp_path / "b.pkl"),
            str(_tests_dir()),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == expected


def _tests_dir():
    from pathlib import Path

    return Path(__file__).parent


def test_repeated_resumes_free_the_replaced_buffer(tmp_path):
    model = make()
    model.learn(100)
    model.save_replay_buffer(tmp_path / "b.pkl")
    refs = []
    for _ in range(3):
        refs.append(weakref.ref(model.replay_buffer))
        model.load_replay_buffer(tmp_path / "b.pkl")
        gc.collect()
    assert all(ref() is None for ref in refs), "no replaced buffer stays alive"


# ------------------------------------------------------------------ checkpoints
def test_checkpoints_keep_the_last_k_and_resume_from_the_newest(tmp_path):
    model = make()
    callback = KeepLastCheckpoints(40, str(tmp_path), name_prefix="raif", keep_last=2)
    model.learn(200, callback=callback)
    kept = list_checkpoints(tmp_path, "raif")
    assert [c.steps for c in kept] == [160, 200]
    assert all(c.replay_buffer is not None for c in kept)
    assert len(list(tmp_path.iterdir())) == 4, "older models and buffers are removed"
    latest = latest_checkpoint(tmp_path, "raif")
    resumed = RAIF.load(latest.model, env=gym.make(ENV_ID))
    resumed.set_logger(configure(None, ["csv"]))
    resumed.load_replay_buffer(latest.replay_buffer)
    assert resumed.num_timesteps == 200 and resumed.replay_buffer.size() == model.replay_buffer.size()
    resumed.learn(240 - resumed.num_timesteps, reset_num_timesteps=False)
    assert resumed.num_timesteps == 240 and resumed._n_updates_done == 240 - 64 + 1


@pytest.mark.parametrize(
    "steps, save_at_end, saved",
    [(50, False, [20, 40]), (50, True, [20, 40, 50]), (40, True, [20, 40])],
    ids=["off-grid-end-not-saved", "off-grid-end-saved", "on-grid-end-saved-once"],
)
def test_save_at_end_adds_the_last_step_once(tmp_path, steps, save_at_end, saved):
    reported = []
    callback = KeepLastCheckpoints(
        20, str(tmp_path), name_prefix="raif", keep_last=5, on_save=reported.append, save_at_end=save_at_end
    )
    make().learn(steps, callback=callback)  # before learning_starts: no updates, only saves
    assert reported == saved
    assert [c.steps for c in list_checkpoints(tmp_path, "raif")] == saved


def test_sb3_checkpoint_callback_works_too(tmp_path):
    from stable_baselines3.common.callbacks import CheckpointCallback

    model = make()
    model.learn(120, callback=CheckpointCallback(60, str(tmp_path), save_replay_buffer=True))
    assert {c.steps for c in list_checkpoints(tmp_path)} == {60, 120}
    RAIF.load(latest_checkpoint(tmp_path).model)


# ------------------------------------------------------------------ atomic saves, clear errors
def test_a_save_killed_midway_leaves_the_previous_model_intact(tmp_path, monkeypatch):
    import stable_baselines3.common.base_class as base_class

    model = make()
    model.save(tmp_path / "m.zip")
    original = (tmp_path / "m.zip").read_bytes()

    def half_written(path, *args, **kwargs):
        with open(path, "wb") as handle:
            handle.write(b"PK\x03\x04 half a zip")
        raise KeyboardInterrupt("killed during save")

    monkeypatch.setattr(base_class, "save_to_zip_file", half_written)
    with pytest.raises(KeyboardInterrupt):
        model.save(tmp_path / "m.zip")
    assert (tmp_path / "m.zip").read_bytes() == original
    assert [p.name for p in tmp_path.iterdir()] == ["m.zip"], "no temporary file left behind"
    RAIF.load(tmp_path / "m.zip")


def test_a_buffer_save_killed_midway_leaves_the_previous_buffer_intact(tmp_path, monkeypatch):
    model = make()
    model.learn(80)
    model.save_replay_buffer(tmp_path / "b.pkl")
    original = (tmp_path / "b.pkl").read_bytes()

    def broken_getstate(self):
        raise MemoryError("killed while pickling")

    monkeypatch.setattr(type(model.replay_buffer), "__getstate__", broken_getstate)
    with pytest.raises(MemoryError):
        model.save_replay_buffer(tmp_path / "b.pkl")
    monkeypatch.undo()
    assert (tmp_path / "b.pkl").read_bytes() == original
    assert [p.name for p in tmp_path.iterdir()] == ["b.pkl"]
    model.load_replay_buffer(tmp_path / "b.pkl")


def test_truncated_and_corrupted_model_files_get_a_clear_error(tmp_path):
    model = make()
    model.save(tmp_path / "m.zip")
    data = (tmp_path / "m.zip").read_bytes()
    (tmp_path / "truncated.zip").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"truncated\.zip is not a readable model file"):
        RAIF.load(tmp_path / "truncated.zip")
    # Flip bytes inside the compressed policy weights: the archive's CRC check catches it.
    with zipfile.ZipFile(tmp_path / "m.zip") as archive:
        info = archive.getinfo("policy.pth")
    corrupted = bytearray(data)
    start = info.header_offset + 30 + len(info.filename) + len(info.extra) + info.compress_size // 2
    corrupted[start : start + 16] = bytes(b ^ 0xFF for b in corrupted[start : start + 16])
    (tmp_path / "corrupted.zip").write_bytes(bytes(corrupted))
    with pytest.raises(ValueError, match=r"corrupted\.zip"):
        RAIF.load(tmp_path / "corrupted.zip")
    with pytest.raises(FileNotFoundError, match="no model file"):
        RAIF.load(tmp_path / "missing")
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as archive:
        archive.writestr("readme.txt", "not a model")
    with pytest.raises(ValueError, match="no 'data' member"):
        RAIF.load(other)


def test_truncated_buffer_file_gets_a_clear_error_and_keeps_the_current_buffer(tmp_path):
    model = make()
    model.learn(80)
    model.save_replay_buffer(tmp_path / "b.pkl")
    data = (tmp_path / "b.pkl").read_bytes()
    (tmp_path / "cut.pkl").write_bytes(data[: len(data) // 3])
    current = model.replay_buffer
    with pytest.raises(ValueError, match=r"cut\.pkl is not a readable replay buffer"):
        model.load_replay_buffer(tmp_path / "cut.pkl")
    assert model.replay_buffer is current


# ------------------------------------------------------------------ non-finite guard
def _inject_nan(model, updates: int):
    """Make the world-model loss nan for the next ``updates`` updates."""
    world_model = model.policy.world_model
    original = world_model.loss
    calls = {"n": 0}

    def loss(*args, **kwargs):
        value, post, metrics = original(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] <= updates:
            value = value * float("nan")
            metrics = {**metrics, "world_model/reward_loss": float("nan")}
        return value, post, metrics

    world_model.loss = loss
    return calls


def _params(model):
    return [p.detach().clone() for p in model.policy.parameters()]


def test_a_nan_update_is_skipped_with_a_warning_and_training_goes_on():
    from sb3_raif.raif.raif import NonFiniteUpdateWarning

    model = make()
    model.learn(65)  # SB3 trains once num_timesteps > learning_starts: 2 updates owed at 65
    before = _params(model)
    _inject_nan(model, updates=2)
    with pytest.warns(NonFiniteUpdateWarning, match="world_model/reward_loss=nan"):
        model.learn(2, reset_num_timesteps=False)  # two updates, both poisoned
    for old, new in zip(before, _params(model)):
        torch.testing.assert_close(old, new, rtol=0, atol=0)
    assert model._skipped_updates == 2
    assert model.logger.name_to_value["train/skipped_updates"] == 2
    model.learn(3, reset_num_timesteps=False)  # clean again: parameters move
    assert any(not torch.equal(o, n) for o, n in zip(before, _params(model)))
    assert model._consecutive_skips == 0


def test_too_many_nan_updates_in_a_row_stop_with_the_last_good_parameters():
    model = make(max_nonfinite_updates=3)
    model.learn(65)
    before = _params(model)
    _inject_nan(model, updates=100)
    with pytest.warns(RuntimeWarning), pytest.raises(RuntimeError, match="3 updates in a row"):
        model.learn(10, reset_num_timesteps=False)
    for old, new in zip(before, _params(model)):
        torch.testing.assert_close(old, new, rtol=0, atol=0)


def test_a_nan_in_behaviour_keeps_the_return_normaliser():
    model = make()
    model.learn(65)
    normalizer = model.policy.behavior.return_normalizer
    state = {k: v.clone() for k, v in normalizer.state_dict().items()}
    actor = [p.detach().clone() for p in model.policy.behavior.actor.parameters()]
    critic = model.policy.behavior.critic
    original = critic.forward

    def nan_values(feat):
        dist = original(feat)
        dist.logits = dist.logits * float("nan")
        return dist

    critic.forward = nan_values
    with pytest.warns(RuntimeWarning, match="behavior/"):
        model.learn(1, reset_num_timesteps=False)
    for key, value in normalizer.state_dict().items():
        torch.testing.assert_close(value, state[key], rtol=0, atol=0)
    for old, new in zip(actor, model.policy.behavior.actor.parameters()):
        torch.testing.assert_close(old, new.detach(), rtol=0, atol=0)
