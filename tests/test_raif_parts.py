"""The R-AIF parts inside RAIF: switches, self-revision during learn(), M+ sampling, logs."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.logger import configure

import sb3_raif  # noqa: F401
from sb3_raif import RAIF

ENV_ID = "sb3_raif/PixelMountainCar-v0"
FAST = dict(preset="debug", learning_starts=64, train_ratio=8, buffer_size=5_000, seed=0)


class Pumping(gym.ActionWrapper):
    """Replaces the agent's action by the energy-pumping controller: every episode succeeds."""

    def action(self, action):
        velocity = self.env.unwrapped.state[1]
        return np.array([1.0 if velocity >= 0 else -1.0], np.float32)


def learn(steps, env=ENV_ID, **kwargs):
    model = RAIF("MultiCamPolicy", env, **{**FAST, **kwargs})
    model.set_logger(configure(None, ["csv"]))
    model.learn(steps)
    return model


def logged(model):
    return set(model.logger.name_to_value)


def test_all_parts_on_by_default_and_logged():
    model = learn(200, env=Pumping(gym.make(ENV_ID)))
    policy = model.policy
    assert policy.crspp is not None and policy.info_gain is not None and policy.use_actor_refresh
    keys = logged(model)
    for key in (
        "crspp/kl",
        "crspp/similarity_pos",
        "ig/nll",
        "behavior/info_gain",
        "behavior/preference_similarity",
        "behavior/actor_refresh_loss",
        "train/positive_fraction",
        "train/rho_mean",
    ):
        assert key in keys, key


def test_successful_episodes_reach_the_positive_buffer_and_are_sampled():
    model = learn(400, env=Pumping(gym.make(ENV_ID)))
    buffer = model.replay_buffer
    revision = model.self_revision_callback
    assert revision.episodes >= 3 and revision.successful_episodes == revision.episodes, revision.episodes
    assert buffer.positive_episodes == revision.episodes
    assert buffer.positive.size() > 0
    # Labels: the rows of M carry positive rates near the goal, and M+ was sampled.
    assert buffer.extras["rho"].max() == 1.0
    assert model.logger.name_to_value["train/positive_fraction"] > 0


def test_failed_episodes_stay_out_of_the_positive_buffer():
    model = learn(250)  # random actions: mountain car is not solved by chance in 100 steps
    assert model.replay_buffer.positive.size() == 0
    rho = model.replay_buffer.extras["rho"]
    assert rho.min() == -1.0, "a failed episode's final observation"
    assert rho.max() == 0.0 and np.isclose(rho, -0.3).any(), "o_{T-1} gets -beta"
    keys = logged(model)
    assert "crspp/similarity_neg" in keys, "failed episodes give negative steps"
    assert "crspp/similarity_pos" not in keys, "no positive step: not measured (nan is not logged)"


@pytest.mark.parametrize(
    "switch, absent, attribute",
    [
        ("use_crspp", ("crspp/kl", "behavior/preference_similarity"), "crspp"),
        ("use_ig", ("ig/nll", "behavior/info_gain"), "info_gain"),
        ("use_actor_refresh", ("behavior/actor_refresh_loss",), None),
        ("use_positive_buffer", ("train/positive_fraction",), None),
    ],
)
def test_each_switch_removes_its_term(switch, absent, attribute):
    model = learn(120, env=Pumping(gym.make(ENV_ID)), **{switch: False})
    keys = logged(model)
    for key in absent:
        assert key not in keys, key
    if attribute is not None:
        assert getattr(model.policy, attribute) is None, "the part is not even built"
    if switch == "use_positive_buffer":
        assert not hasattr(model.replay_buffer, "positive"), "M+ is not even built"


def test_dreamer_baseline_has_no_r_aif_parts():
    model = learn(120, use_crspp=False, use_ig=False, use_actor_refresh=False, use_positive_buffer=False)
    keys = logged(model)
    assert not any(k.startswith(("crspp/", "ig/")) for k in keys)
    assert model.self_revision_callback is None
    names = model.policy.optimizer_names()
    assert "info_gain_optimizer" not in names


def test_preferred_images_one_per_step_and_camera():
    model = RAIF("MultiCamPolicy", ENV_ID, **FAST)
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=0)
    frames = [obs]
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
        frames.append(obs)
    images = model.preferred_images(np.stack(frames))
    assert set(images) == {"image"}
    assert images["image"].shape == (6, 64, 64, 3) and images["image"].dtype == np.uint8
    baseline = RAIF("MultiCamPolicy", ENV_ID, use_crspp=False, **FAST)
    with pytest.raises(ValueError, match="use_crspp=False"):
        baseline.preferred_images(np.stack(frames))


def test_preferred_images_for_several_cameras():
    from gymnasium.wrappers import TimeLimit

    from sb3_raif.envs import make_metaworld

    env = TimeLimit(make_metaworld("reach", image_size=32), 20)
    model = RAIF("MultiCamPolicy", env, **FAST)
    obs, _ = env.reset(seed=0)
    seq = {k: np.stack([v, v, v]) for k, v in obs.items()}
    images = model.preferred_images(seq, episode_start=np.array([True, False, False]))
    assert set(images) == {"cam0", "cam1", "cam2"}
    assert all(img.shape == (3, 32, 32, 3) for img in images.values())


def test_self_revision_labels_episodes_of_every_env():
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([lambda: Pumping(gym.make(ENV_ID))] * 2)
    model = learn(300, env=env, train_ratio=4)
    revision = model.self_revision_callback
    ends = [len(model.replay_buffer.last_episode_rows(i)) for i in range(2)]
    assert all(n > 0 for n in ends), "both envs finished episodes"
    assert revision.episodes == model.replay_buffer.positive_episodes >= 4
    for i in range(2):
        rows = model.replay_buffer.last_episode_rows(i)
        assert model.replay_buffer.get_extra(i, rows, "rho")[-1] == 1.0


def test_weight_init_trunc_normal_starts_every_part_as_the_authors_code(tmp_path):
    import torch
    from torch import nn

    from sb3_raif.raif.behavior import Critic

    model = RAIF("MultiCamPolicy", ENV_ID, policy_kwargs=dict(weight_init="trunc_normal"), **FAST)
    policy = model.policy
    ig = policy.info_gain
    assert not ig.b_mean.any() and torch.all(ig.b_std == 2.0), "zero biases, the std head's +2 kept"
    std = (2.0 / (ig.w_mean.shape[1] + ig.target_dim)) ** 0.5
    assert float(ig.w_mean.detach().abs().max()) <= 2.0 * std / 0.87962566 + 1e-6
    layers = (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)
    biases = [m.bias for m in policy.modules() if isinstance(m, layers) and m.bias is not None]
    assert biases and not any(bias.any() for bias in biases)
    critic = next(m for m in policy.modules() if isinstance(m, Critic))
    for slow, fast in zip(critic.slow.parameters(), critic.net.parameters()):
        assert torch.equal(slow, fast), "the slow critic starts as the critic"
    model.save(tmp_path / "model")
    assert RAIF.load(tmp_path / "model").policy.weight_init == "trunc_normal"
    assert RAIF("MultiCamPolicy", ENV_ID, **FAST).policy.weight_init == "torch"
    with pytest.raises(ValueError, match="weight_init must be one of"):
        RAIF("MultiCamPolicy", ENV_ID, policy_kwargs=dict(weight_init="xavier"), **FAST)
