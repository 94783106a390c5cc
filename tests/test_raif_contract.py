"""SB3 contract of RAIF: save/load, predict with state, VecEnv, callbacks, seeding, progress bar."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_raif  # noqa: F401
from sb3_raif import RAIF
from sb3_raif.raif.callbacks import ImaginationCallback

ENV_ID = "sb3_raif/PixelMountainCar-v0"
FAST = dict(preset="debug", learning_starts=64, train_ratio=32, buffer_size=5_000)


def make_model(env=ENV_ID, seed=0, **kwargs):
    return RAIF("MultiCamPolicy", env, seed=seed, **{**FAST, **kwargs})


def test_learn_runs_updates_and_logs_train_ratio():
    model = make_model()
    model.learn(160)
    # updates owed: one per B*T/train_ratio = 4*8/32 = 1 env step after learning_starts
    assert model._n_updates_done == 160 - 64 + 1
    assert model.replay_buffer.size() > 160


def test_predict_with_state_and_episode_start():
    model = make_model()
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=0)
    action, state = model.predict(obs, deterministic=True)
    assert action.shape == (1,) and -1 <= action[0] <= 1
    action2, state2 = model.predict(obs, state=state, episode_start=np.array([False]), deterministic=True)
    assert state2.deter.shape == state.deter.shape
    # A reset at episode_start gives the same action as a fresh state.
    action3, _ = model.predict(obs, state=state2, episode_start=np.array([True]), deterministic=True)
    np.testing.assert_allclose(action3, action, rtol=1e-5, atol=1e-6)


def _latents_and_actions(model, obs, draws=8):
    """The latent and the action of ``draws`` sampled predicts from the same first observation."""
    out = [model.predict(obs, deterministic=False) for _ in range(draws)]
    return np.stack([s.stoch[0] for _, s in out]), np.stack([a for a, _ in out])


def test_acting_latent_mode_samples_the_action_on_the_posterior_mode(tmp_path):
    obs, _ = gym.make(ENV_ID).reset(seed=0)
    th.manual_seed(0)
    sampled_latents, _ = _latents_and_actions(make_model(), obs)
    # The untrained posterior is spread out: its draws differ from step to step.
    assert not all(np.array_equal(sampled_latents[0], z) for z in sampled_latents[1:])
    model = make_model(policy_kwargs=dict(acting_latent="mode"))
    latents, actions = _latents_and_actions(model, obs)
    _, mode_state = model.predict(obs, deterministic=True)
    assert all(np.array_equal(z, mode_state.stoch[0]) for z in latents)
    assert len(np.unique(actions)) > 1  # the action is still drawn
    path = tmp_path / "raif.zip"
    model.save(path)
    assert RAIF.load(path).policy.acting_latent == "mode"


def test_acting_latent_names_the_choices():
    with pytest.raises(ValueError, match=r"acting_latent must be one of \('sample', 'mode'\), got 'argmax'"):
        make_model(policy_kwargs=dict(acting_latent="argmax"))


def test_save_load_round_trip_keeps_deterministic_actions(tmp_path):
    model = make_model()
    model.learn(100)
    obs, _ = gym.make(ENV_ID).reset(seed=3)
    expected, _ = model.predict(obs, deterministic=True)
    path = tmp_path / "raif.zip"
    model.save(path)
    loaded = RAIF.load(path, env=gym.make(ENV_ID))
    got, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(got, expected)
    # Optimiser moments, the slow critic and the return normaliser are restored too.
    for a, b in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values()):
        assert th.equal(a, b)
    sa = model.policy.world_model_optimizer.state_dict()["state"]
    sb = loaded.policy.world_model_optimizer.state_dict()["state"]
    assert sa.keys() == sb.keys() and all(th.equal(sa[k]["exp_avg"], sb[k]["exp_avg"]) for k in sa)


def test_load_in_a_new_process_reproduces_predictions(tmp_path):
    model = make_model()
    model.learn(80)
    path = tmp_path / "raif.zip"
    model.save(path)
    obs, _ = gym.make(ENV_ID).reset(seed=5)
    np.save(tmp_path / "obs.npy", obs)
    expected, _ = model.predict(obs, deterministic=True)
    code = (
        "import numpy as np, sb3_raif; from sb3_raif import RAIF;"
        f"m = RAIF.load(r'{path}');"
        f"a, _ = m.predict(np.load(r'{tmp_path / 'obs.npy'}'), deterministic=True);"
        "print(repr(a.tolist()))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert eval(out.stdout.strip().splitlines()[-1]) == expected.tolist()


def test_evaluate_policy_works():
    model = make_model()
    env = make_vec_env(ENV_ID, n_envs=1)
    mean, std = evaluate_policy(model, env, n_eval_episodes=2, deterministic=True)
    assert mean <= 0 and np.isfinite(std)


def test_dummy_vec_env_with_two_envs():
    env = DummyVecEnv([lambda: gym.make(ENV_ID)] * 2)
    model = make_model(env)
    model.learn(120)
    assert model.n_envs == 2
    assert model._n_updates_done == 120 - 64 + 1
    assert (model.replay_buffer.size_per_env() > 50).all()


def test_sb3_callbacks_run(tmp_path):
    model = make_model()
    eval_env = gym.make(ENV_ID)
    callbacks = [
        CheckpointCallback(save_freq=50, save_path=str(tmp_path)),
        EvalCallback(eval_env, eval_freq=60, n_eval_episodes=1),
    ]
    model.learn(130, callback=callbacks)
    assert len(list(tmp_path.glob("*.zip"))) >= 2
    assert isinstance(model.imagination_callback, ImaginationCallback)


def test_custom_imagination_callback_replaces_the_default():
    class Frozen(ImaginationCallback):
        def __init__(self):
            super().__init__(train_actor=False, record=True)

    callback = Frozen()
    model = make_model()
    before = [p.clone() for p in model.policy.behavior.actor.parameters()]
    model.learn(100, callback=callback)
    assert model.imagination_callback is callback and callback.n_imaginations > 0
    assert callback.last_rollout is not None
    for a, b in zip(before, model.policy.behavior.actor.parameters()):
        assert th.equal(a, b), "a frozen actor does not change"


def test_same_seed_same_first_losses():
    def losses():
        model = make_model(seed=7)
        model.learn(70)
        return {k: v for k, v in model.logger.name_to_value.items() if k.startswith("world_model")}

    a, b = losses(), losses()
    assert a and a == b


def test_progress_bar():
    make_model().learn(70, progress_bar=True)


def test_policy_aliases_and_errors():
    RAIF("CnnPolicy", ENV_ID, **FAST)
    RAIF("MlpPolicy", "sb3_raif/PixelMountainCar-State-v0", **FAST)
    with pytest.raises(ValueError, match="MlpPolicy expects a 1-D vector Box"):
        RAIF("MlpPolicy", ENV_ID, **FAST)
    with pytest.raises(ValueError, match="continuous Box action space"):
        RAIF("MlpPolicy", "CartPole-v1", **FAST)
    with pytest.raises(ValueError, match=r"(?i)unknown preset .huge.; valid presets: debug"):
        RAIF("CnnPolicy", ENV_ID, preset="huge")
