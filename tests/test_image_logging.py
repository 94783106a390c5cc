"""Pictures: open-loop prediction, goal images, their TensorBoard callbacks and the Figure-3 command."""

import io
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium.wrappers import TimeLimit
from PIL import Image as PILImage
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

import sb3_raif  # noqa: F401
from sb3_raif import RAIF
from sb3_raif.diagnostics.image_logging import OpenLoopPredictionCallback, PreferredImagesCallback
from sb3_raif.raif import visualization

ENV_ID = "sb3_raif/PixelMountainCar-v0"
# The pictures here come through the world model's decoder; the auxiliary preference decoder, on by
# default with CRSPP, has its own tests (test_preference_decoder.py).
FAST = dict(
    preset="debug",
    learning_starts=64,
    train_ratio=32,
    buffer_size=5_000,
    seed=0,
    policy_kwargs=dict(preference_decoder=False),
)


def filled_model(steps=80, **kwargs):
    """A RAIF whose buffer holds ``steps`` random transitions (no training)."""
    model = RAIF("MultiCamPolicy", TimeLimit(gym.make(ENV_ID), 40), **{**FAST, **kwargs})
    model.learn(steps)  # learning_starts > steps: random actions, no update
    return model


@pytest.fixture(scope="module")
def model():
    return filled_model(60, learning_starts=1_000)


def test_difference_image_is_mid_grey_where_exact():
    a = np.array([[0, 255, 100]], np.uint8)
    assert visualization.difference_image(a, a).tolist() == [[128, 128, 128]]
    assert visualization.difference_image(np.uint8([[255]]), np.uint8([[0]])).tolist() == [[255]]
    assert visualization.difference_image(np.uint8([[0]]), np.uint8([[255]])).tolist() == [[0]]


def test_image_strip_places_rows_and_evenly_spaced_columns():
    rows = [
        np.full((5, 2, 3, 3), t, np.uint8) + np.arange(5, dtype=np.uint8)[:, None, None, None]
        for t in (0, 100)
    ]
    strip = visualization.image_strip(rows, frames=3, scale=2)
    assert strip.shape == (2 * 2 * 2, 3 * 3 * 2, 3) and strip.dtype == np.uint8
    # columns are t = 0, 2, 4; the second row adds 100
    assert [strip[0, 6 * c, 0] for c in range(3)] == [0, 2, 4]
    assert [strip[4, 6 * c, 0] for c in range(3)] == [100, 102, 104]
    with pytest.raises(ValueError, match="same length"):
        visualization.image_strip([rows[0], rows[1][:3]])


def test_prediction_video_layout():
    parts = {
        name: np.full((2, 4, 8, 6, 3), value, np.uint8)
        for name, value in (("truth", 1), ("model", 2), ("error", 3))
    }
    parts["truth"][1] = 9
    video = visualization.prediction_video(parts)
    assert video.shape == (4, 3, 3 * 8, 2 * 6)
    assert video[0, 0, 0, 0] == 1 and video[0, 0, 8, 0] == 2 and video[0, 0, 16, 0] == 3
    assert video[0, 0, 0, 6] == 9  # the second sequence is to the right
    assert visualization.prediction_video(parts, max_sequences=1).shape == (4, 3, 24, 6)


def test_open_loop_prediction_ignores_frames_after_the_context(model):
    batch = model.replay_buffer.sample(2, 12, rng=np.random.default_rng(0))
    out = visualization.open_loop_prediction(model.policy, batch.obs, batch.action, batch.is_first, context=4)
    parts = out["image"]
    assert set(parts) == {"truth", "model", "error"}
    assert all(v.shape == (2, 12, 64, 64, 3) and v.dtype == np.uint8 for v in parts.values())
    assert np.array_equal(parts["truth"], batch.obs.movedim(-3, -1).numpy())
    # open loop: frames after the context do not change the prediction; a context frame does
    late = batch.obs.clone()
    late[:, 4:] = 255 - late[:, 4:]
    again = visualization.open_loop_prediction(model.policy, late, batch.action, batch.is_first, context=4)[
        "image"
    ]
    assert np.array_equal(again["model"], parts["model"])
    early = batch.obs.clone()
    early[:, 1] = 255 - early[:, 1]
    changed = visualization.open_loop_prediction(
        model.policy, early, batch.action, batch.is_first, context=4
    )["image"]
    assert not np.array_equal(changed["model"][:, 4:], parts["model"][:, 4:])
    with pytest.raises(ValueError, match="context"):
        visualization.open_loop_prediction(model.policy, batch.obs, batch.action, batch.is_first, context=12)


def test_open_loop_goal_images_follow_the_preference_rollout(model):
    batch = model.replay_buffer.sample(1, 10, rng=np.random.default_rng(1))
    obs, is_first = batch.obs[0], batch.is_first[0]
    goals = visualization.preferred_images(model.policy, obs, is_first, mode="open_loop", context=3)["image"]
    assert goals.shape == (10, 64, 64, 3) and goals.dtype == np.uint8
    flipped = obs.clone()
    flipped[3:] = 255 - flipped[3:]
    same = visualization.preferred_images(model.policy, flipped, is_first, mode="open_loop", context=3)[
        "image"
    ]
    assert np.array_equal(same, goals)
    # per step (posterior) goals do see every observation
    post = visualization.preferred_images(model.policy, obs, is_first)["image"]
    post_flipped = visualization.preferred_images(model.policy, flipped, is_first)["image"]
    assert not np.array_equal(post[3:], post_flipped[3:])
    with pytest.raises(ValueError, match="mode must be one of"):
        visualization.preferred_images(model.policy, obs, is_first, mode="prior")


def test_goals_ahead_are_the_preference_rollout_from_each_posterior(model):
    batch = model.replay_buffer.sample(1, 10, rng=np.random.default_rng(4))
    obs, is_first = batch.obs[0], batch.is_first[0]
    policy, crspp = model.policy, model.policy.crspp
    goals = visualization.preferred_images(policy, obs, is_first, mode="ahead", horizon=3)["image"]
    assert goals.shape == (10, 64, 64, 3) and goals.dtype == np.uint8
    with th.no_grad():
        embed = policy.world_model.encode_obs(obs)[None]
        post, _ = crspp.observe(embed, is_first[None], sample=False)
        state = {key: value[0, 6:7] for key, value in post.items()}
        for _ in range(3):
            state = crspp.img_step(state, sample=False)
        decoded = policy.world_model.decoder(crspp.get_feat(state))["image"]
    expected = policy.world_model.images_to_uint8(decoded).movedim(-3, -1).numpy()[0]
    assert np.array_equal(goals[6], expected)
    # a goal depends on the observations up to its step only
    late = obs.clone()
    late[7:] = 255 - late[7:]
    again = visualization.preferred_images(policy, late, is_first, mode="ahead", horizon=3)["image"]
    assert np.array_equal(again[:7], goals[:7]) and not np.array_equal(again[7:], goals[7:])
    # RAIF.preferred_images looks as far ahead as the agent imagines, unless told otherwise
    frames = obs.movedim(-3, -1).numpy()
    default = model.preferred_images(frames, is_first.numpy().astype(bool), mode="ahead")["image"]
    far = visualization.preferred_images(
        policy, obs, is_first, mode="ahead", horizon=model.imagination_horizon
    )
    near = visualization.preferred_images(policy, obs, is_first, mode="ahead", horizon=1)
    # (the HWC -> CHW copy may take another convolution path: off by one grey level at most)
    assert np.abs(default.astype(int) - far["image"]).max() <= 1
    assert np.abs(default.astype(int) - near["image"]).max() > 1
    with pytest.raises(ValueError, match="horizon"):
        visualization.preferred_images(policy, obs, is_first, mode="ahead", horizon=0)


def test_preference_alignment_of_crspp_to_world_model(model, monkeypatch):
    batch = model.replay_buffer.sample(1, 8, rng=np.random.default_rng(5))
    obs, action, is_first = batch.obs[0], batch.action[0], batch.is_first[0]
    policy = model.policy
    stats = visualization.preference_alignment(policy, obs, action, is_first)
    assert set(stats) == {
        "feature_cosine", "deter_cosine", "stoch_agreement", "chance", "reconstruction_mse", "preference_mse"
    }  # fmt: skip
    assert stats["chance"] == pytest.approx(1.0 / model.policy.preset.classes)
    assert 0.0 <= stats["stoch_agreement"] <= 1.0 and -1.0 <= stats["feature_cosine"] <= 1.0
    # a CRSPP whose posterior is the world model's agrees everywhere and decodes the same pictures
    world_model = policy.world_model

    def world_model_posterior(embed, is_first_, state=None, sample=True, compiled=False):
        return world_model.rssm.observe(embed, action[None], is_first_, sample=sample)

    monkeypatch.setattr(policy.crspp, "observe", world_model_posterior)
    same = visualization.preference_alignment(policy, obs, action, is_first)
    assert same["feature_cosine"] == pytest.approx(1.0, abs=1e-5)
    assert same["deter_cosine"] == pytest.approx(1.0, abs=1e-5)
    assert same["stoch_agreement"] == 1.0
    assert same["preference_mse"] == pytest.approx(same["reconstruction_mse"])
    assert same["reconstruction_mse"] == pytest.approx(stats["reconstruction_mse"])


def test_callback_sampling_leaves_the_training_stream_alone(model):
    buffer = model.replay_buffer
    before = buffer._rng.bit_generator.state
    callback = PreferredImagesCallback(log_freq=1, length=8)
    callback.init_callback(model)
    assert callback._window(1, 8) is not None
    assert buffer._rng.bit_generator.state == before


def test_callbacks_reject_bad_arguments_and_models():
    with pytest.raises(ValueError, match="log_freq"):
        OpenLoopPredictionCallback(log_freq=0)
    with pytest.raises(ValueError, match="context"):
        OpenLoopPredictionCallback(length=5, context=5)
    with pytest.raises(ValueError, match="mode"):
        PreferredImagesCallback(mode="goal")
    from stable_baselines3 import SAC

    sac = SAC("MlpPolicy", "Pendulum-v1", buffer_size=100)
    with pytest.raises(TypeError, match="RAIF or Dreamer"):
        OpenLoopPredictionCallback().init_callback(sac)
    vectors = RAIF("MlpPolicy", "sb3_raif/PixelMountainCar-State-v0", **FAST)
    with pytest.raises(ValueError, match="vectors only"):
        OpenLoopPredictionCallback().init_callback(vectors)
    baseline = RAIF("MultiCamPolicy", ENV_ID, use_crspp=False, **FAST)
    with pytest.raises(ValueError, match="use_crspp=False"):
        PreferredImagesCallback().init_callback(baseline)


def read_events(folder):
    files = sorted(Path(folder).rglob("events.out.tfevents.*"))
    assert files, f"no TensorBoard event file under {folder}"
    events = EventAccumulator(str(files[0]), size_guidance={"images": 0, "scalars": 0})
    events.Reload()
    return events


def test_callbacks_write_videos_and_images_to_tensorboard(tmp_path):
    env = TimeLimit(gym.make(ENV_ID), 30)  # short episodes: a log dump every episode
    model = RAIF("MultiCamPolicy", env, tensorboard_log=str(tmp_path), **FAST)
    video = OpenLoopPredictionCallback(log_freq=40, n_sequences=2, length=12, context=4, fps=5)
    goals = PreferredImagesCallback(log_freq=40, length=16, frames=4)
    model.learn(130, callback=[video, goals], log_interval=1)
    assert video.n_logged == 3 and goals.n_logged == 3
    events = read_events(tmp_path)
    assert {"open_loop/image", "preferences/image"} <= set(events.Tags()["images"])
    assert "open_loop/image_mse" in events.Tags()["scalars"]

    clip = events.Images("open_loop/image")[-1]
    assert (clip.height, clip.width) == (3 * 64, 2 * 64)
    gif = PILImage.open(io.BytesIO(clip.encoded_image_string))
    assert gif.format == "GIF" and gif.n_frames == 12 and gif.size == (2 * 64, 3 * 64)

    strip = events.Images("preferences/image")[-1]
    png = PILImage.open(io.BytesIO(strip.encoded_image_string))
    assert png.format == "PNG" and png.mode == "RGB" and png.size == (4 * 64, 2 * 64)
    pixels = np.asarray(png)
    assert pixels.dtype == np.uint8 and pixels.shape == (128, 256, 3)


def test_zoo_hyperparameters_switch_the_callbacks_on():
    import yaml
    from rl_zoo3.utils import get_callback_list

    block = yaml.safe_load(
        """
        callback:
          - sb3_raif.diagnostics.image_logging.OpenLoopPredictionCallback: {log_freq: 500, n_sequences: 2}
          - sb3_raif.diagnostics.image_logging.PreferredImagesCallback: {log_freq: 700, mode: open_loop}
        """
    )
    video, goals = get_callback_list(block)
    assert isinstance(video, OpenLoopPredictionCallback) and video.log_freq == 500 and video.n_sequences == 2
    assert isinstance(goals, PreferredImagesCallback) and goals.mode == "open_loop"


def test_report_preferences_writes_the_figure_strip(tmp_path, capsys):
    from sb3_raif.report import main

    model = RAIF("MultiCamPolicy", ENV_ID, **FAST)
    model.save(tmp_path / "agent.zip")
    out = tmp_path / "fig" / "prefs.png"
    argv = ["preferences", str(tmp_path / "agent.zip"), ENV_ID, "--out", str(out), "--max-steps", "7"]
    assert main([*argv, "--frames", "4", "--scale", "1"]) == 0
    printed = capsys.readouterr().out
    assert "did not succeed" in printed and "stoch_agreement" in printed
    picture = np.asarray(PILImage.open(out))
    assert picture.shape == (2 * 64, 4 * 64, 3)
    # one goal row per mode, in the order given
    assert (
        main([*argv, "--frames", "4", "--scale", "1", "--mode", "posterior", "ahead", "--horizon", "2"]) == 0
    )
    both = np.asarray(PILImage.open(out))
    assert both.shape == (3 * 64, 4 * 64, 3)
    assert np.array_equal(both[:128], picture)
    # the top row shows the episode's observations: its first column is the reset frame
    env = gym.make(ENV_ID)
    first, _ = env.reset(seed=0)
    assert np.array_equal(picture[:64, :64], first)


def test_report_preferences_clear_errors(tmp_path, capsys):
    from sb3_raif.report import main

    assert main(["preferences", str(tmp_path / "missing.zip"), ENV_ID]) == 2
    assert "no model file" in capsys.readouterr().err
    assert main(["preferences", str(tmp_path / "missing.zip"), "NoSuchEnv-v0"]) == 2
    assert "cannot make env" in capsys.readouterr().err
    model = RAIF("MultiCamPolicy", ENV_ID, **FAST)
    model.save(tmp_path / "agent.zip")
    assert main(["preferences", str(tmp_path / "agent.zip"), ENV_ID, "--out", str(tmp_path / "x.jpg")]) == 2
    assert ".png" in capsys.readouterr().err
    assert main(["preferences", str(tmp_path / "agent.zip"), ENV_ID, "--fit-crspp", "3"]) == 2
    assert "without expert_data" in capsys.readouterr().err


def test_preference_strip_for_several_cameras():
    from sb3_raif.diagnostics.figures import preference_strip

    obs = {k: np.full((6, 8, 8, 3), i, np.uint8) for i, k in enumerate(("cam0", "cam1"))}
    goals = {k: np.full((6, 8, 8, 3), 50 + i, np.uint8) for i, k in enumerate(("cam0", "cam1"))}
    strip = preference_strip(obs, goals, frames=3, scale=1)
    assert strip.shape == (4 * 8, 3 * 8, 3)
    assert [strip[8 * r, 0, 0] for r in range(4)] == [0, 50, 1, 51]
    ahead = {k: np.full((6, 8, 8, 3), 90 + i, np.uint8) for i, k in enumerate(("cam0", "cam1"))}
    strip = preference_strip(obs, [goals, ahead], frames=3, scale=1)
    assert [strip[8 * r, 0, 0] for r in range(6)] == [0, 50, 90, 1, 51, 91]
    with pytest.raises(ValueError, match="at least one"):
        preference_strip(obs, [], frames=3)


def test_pictures_are_numpy_and_leave_grad_mode_on(model):
    batch = model.replay_buffer.sample(1, 6, rng=np.random.default_rng(2))
    out = visualization.open_loop_prediction(model.policy, batch.obs, batch.action, batch.is_first, context=2)
    assert isinstance(out["image"]["model"], np.ndarray)
    assert th.is_grad_enabled()


def test_record_episode_and_open_loop_strip():
    from sb3_raif.diagnostics.figures import open_loop_strip, record_episode

    model = RAIF("MultiCamPolicy", ENV_ID, **FAST)
    episode = record_episode(model, gym.make(ENV_ID), max_steps=9, seed=3)
    assert episode.observations.shape == (10, 64, 64, 3) and episode.actions.shape == (9, 1)
    assert not episode.success
    strip = open_loop_strip(model, episode, context=3, frames=5, scale=1)
    assert strip.shape == (3 * 64, 5 * 64, 3) and strip.dtype == np.uint8
    assert np.array_equal(strip[:64, :64], episode.observations[0])  # top row: the real frames


class _SucceedsOnceThenGoesOn(gym.Wrapper):
    """Success at step 2 only, truncation at step 5: a task that continues after success."""

    def reset(self, **kwargs):
        self.steps = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, _, _, info = self.env.step(action)
        self.steps += 1
        return obs, reward, False, self.steps == 5, {**info, "is_success": self.steps == 2}


def test_record_episode_counts_a_success_before_the_last_step():
    from sb3_raif.diagnostics.figures import record_episode

    model = RAIF("MultiCamPolicy", ENV_ID, **FAST)
    episode = record_episode(model, _SucceedsOnceThenGoesOn(gym.make(ENV_ID)), seed=3)
    assert episode.actions.shape == (5, 1) and episode.success


def test_demo_pictures_for_the_episode_the_agent_plays(tmp_path):
    from sb3_raif.demo import pictures

    model = RAIF("MultiCamPolicy", TimeLimit(gym.make(ENV_ID), 12), **FAST)
    goal_png, open_png = pictures(model, tmp_path)
    goal, prediction = np.asarray(PILImage.open(goal_png)), np.asarray(PILImage.open(open_png))
    assert goal.shape[0] == 2 * 64 * 2 and prediction.shape[0] == 3 * 64 * 2
    assert goal.shape[1] == prediction.shape[1] == 10 * 64 * 2
