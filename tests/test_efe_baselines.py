"""The active-inference baselines DAIVPG-G and Himst-G: their objective by hand, the SB3 contract
RAIF passes, and a short learning run."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env

import sb3_raif  # noqa: F401
from sb3_raif import DAIVPG, HimstAIF
from sb3_raif.common.presets import get_preset
from sb3_raif.daivpg.efe import EFEBehavior, efe_target, epistemic_value, step_cost
from sb3_raif.daivpg.policies import EFEMultiCamPolicy

ENV_ID = "sb3_raif/PixelMountainCar-v0"
FAST = dict(preset="debug", learning_starts=64, train_ratio=32, buffer_size=5_000)


# ------------------------------------------------------------------------------ the objective
def test_epistemic_values_by_hand():
    # one categorical of two classes: posterior (0.75, 0.25), prior (0.5, 0.5)
    post = th.log(th.tensor([[[0.75, 0.25]]]))
    prior = th.log(th.tensor([[[0.5, 0.5]]]))
    kl = 0.75 * math.log(0.75 / 0.5) + 0.25 * math.log(0.25 / 0.5)
    assert epistemic_value(post, prior, "kl", unimix=0.0).item() == pytest.approx(kl, abs=1e-6)
    assert epistemic_value(post, prior, "squared_error", unimix=0.0).item() == pytest.approx(0.125, abs=1e-6)
    assert epistemic_value(prior, prior, "kl", unimix=0.0).item() == pytest.approx(0.0, abs=1e-7)
    # two categoricals, the second predicted exactly: the KL sums them, the squared error averages
    post2, prior2 = th.cat([post, prior], -2), th.cat([prior, prior], -2)
    assert epistemic_value(post2, prior2, "kl", unimix=0.0).item() == pytest.approx(kl, abs=1e-6)
    assert epistemic_value(post2, prior2, "squared_error", unimix=0.0).item() == pytest.approx(0.0625)
    with pytest.raises(ValueError, match=r"epistemic must be one of \('kl', 'squared_error'\), got 'mse'"):
        epistemic_value(post, prior, "mse")


def test_step_cost_and_target_by_hand():
    cost = step_cost(th.tensor([-1.0, 0.0]), th.tensor([0.5, 0.25]), epistemic_scale=2.0)
    assert cost.tolist() == [0.0, -0.5]  # -r - 2 e: the epistemic value lowers G
    # Himst's sign: the prediction error raises G
    assert step_cost(th.tensor([-1.0]), th.tensor([0.5]), epistemic_scale=-1.0).tolist() == [1.5]
    target = efe_target(cost, th.tensor([3.0, 3.0]), th.tensor([1.0, 0.0]), gamma=0.9)
    assert target.tolist() == pytest.approx([2.7, -0.5])  # no bootstrap past a terminal


def _window(T=4, A=1, F=None, seed=0):
    g = th.Generator().manual_seed(seed)
    preset = get_preset("debug")
    F = F or preset.deter + preset.stoch * preset.classes
    return dict(
        feat=th.randn(1, T, F, generator=g),
        action=th.rand(1, T, A, generator=g) * 2 - 1,
        reward=-th.ones(1, T),
        cont=th.ones(1, T),
        is_first=th.tensor([[1.0, 0.0, 1.0, 0.0]]),
        epistemic=th.full((1, T), 0.5),
    )


def test_the_untrained_value_targets_the_step_cost_and_boundaries_are_left_out():
    th.manual_seed(0)
    behavior = EFEBehavior(get_preset("debug"), feat_dim=_window()["feat"].shape[-1], action_dim=1)
    window = _window()
    _, value_loss, metrics = behavior.losses(**window, gamma=0.99, precision=1.0, epistemic_scale=1.0)
    # the value's output layer starts at zero: G = 0 everywhere, so the target is the cost 1 - 0.5
    assert metrics["efe/value"].item() == pytest.approx(0.0, abs=1e-6)
    assert metrics["efe/target"].item() == pytest.approx(0.5, abs=1e-5)
    # the transition into row 2 (an episode start) is not one: its reward changes no target
    changed = dict(window, reward=th.tensor([[-1.0, -1.0, -7.0, -1.0]]))
    _, _, same = behavior.losses(**changed, gamma=0.99, precision=1.0, epistemic_scale=1.0)
    assert same["efe/target"].item() == pytest.approx(0.5, abs=1e-5)
    changed = dict(window, reward=th.tensor([[-1.0, -7.0, -1.0, -1.0]]))
    _, _, other = behavior.losses(**changed, gamma=0.99, precision=1.0, epistemic_scale=1.0)
    assert other["efe/target"].item() == pytest.approx((6.5 + 0.5) / 2, abs=1e-5)
    assert value_loss.item() == pytest.approx(math.log(get_preset("debug").reward_bins), abs=1e-4)


def test_the_policy_moves_to_the_actions_of_lowest_G():
    """The actor minimises E_pi[precision * G(s, a) + log pi(a | s)]: with G(s, a) = (a - 0.5)^2
    and precision 100 its mode goes to 0.5, and the value gets no gradient from that loss."""
    th.manual_seed(0)
    window = _window()
    behavior = EFEBehavior(get_preset("debug"), feat_dim=window["feat"].shape[-1], action_dim=1)
    true_efe = behavior.efe

    def efe(feat, action, slow=False):
        return (action - 0.5).square().sum(-1) + 0.0 * true_efe(feat, action, slow)

    behavior.efe = efe  # type: ignore[method-assign]
    optimizer = th.optim.Adam(behavior.actor_parameters(), lr=1e-2)
    for _ in range(300):
        policy_loss, _, _ = behavior.losses(**window, gamma=0.99, precision=100.0, epistemic_scale=1.0)
        optimizer.zero_grad()
        policy_loss.backward()
        assert all(p.grad is None for p in behavior.critic_parameters())
        optimizer.step()
    mode = behavior.actor(window["feat"]).mode()
    assert mode.sub(0.5).abs().max().item() < 0.05


# ------------------------------------------------------------------------------ the SB3 contract
@pytest.mark.parametrize(
    "cls, precision, epistemic, scale, value_lr",
    [(DAIVPG, 1.0, "kl", 1.0, 1e-3), (HimstAIF, 12.0, "squared_error", -1.0, 1e-4)],
)
def test_learn_predict_save_load_and_go_on(tmp_path, cls, precision, epistemic, scale, value_lr):
    model = cls("MultiCamPolicy", ENV_ID, seed=0, tensorboard_log=str(tmp_path / "tb"), **FAST)
    assert isinstance(model.policy, EFEMultiCamPolicy)
    policy = model.policy
    assert (policy.efe_precision, policy.epistemic, policy.epistemic_scale) == (precision, epistemic, scale)
    assert policy.critic_optimizer.param_groups[0]["lr"] == value_lr  # the original's
    assert policy.actor_optimizer.param_groups[0]["lr"] == 1e-3
    assert model.policy.crspp is None and model.policy.info_gain is None
    model.learn(160)
    assert model._n_updates_done == 160 - 64 + 1
    assert [p.name for p in (tmp_path / "tb").iterdir()] == [f"{cls.__name__}_1"], "named for the algorithm"
    values = model.logger.name_to_value
    for key in ("efe/value", "efe/td_error", "efe/epistemic", "behavior/actor_loss", "behavior/critic_loss"):
        assert key in values and np.isfinite(values[key]), key
    obs, _ = gym.make(ENV_ID).reset(seed=3)
    action, state = model.predict(obs, deterministic=True)
    action2, _ = model.predict(obs, state=state, episode_start=np.array([False]), deterministic=True)
    assert action.shape == action2.shape == (1,)
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = cls.load(path)
    assert type(loaded) is cls and type(loaded.policy) is EFEMultiCamPolicy
    assert (loaded.policy.efe_precision, loaded.policy.epistemic) == (precision, epistemic)
    assert loaded.epistemic_scale == loaded.policy.epistemic_scale == scale
    again, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(again, action, rtol=1e-5, atol=1e-6)
    loaded.set_env(gym.make(ENV_ID))
    loaded.learn(40, reset_num_timesteps=False)  # training goes on from the loaded state
    assert loaded._n_updates_done > model._n_updates_done


def test_two_envs_and_sb3_callbacks(tmp_path):
    env = make_vec_env(ENV_ID, n_envs=2, seed=0)
    model = DAIVPG("MultiCamPolicy", env, seed=0, **FAST)
    model.learn(100, callback=CheckpointCallback(50, str(tmp_path), name_prefix="daivpg"))
    assert sorted(p.name for p in tmp_path.glob("daivpg_*.zip"))
    assert model.num_timesteps >= 100 and model._n_updates_done > 0


def test_same_seed_same_first_losses():
    def first_losses():
        model = DAIVPG("MultiCamPolicy", ENV_ID, seed=3, **FAST)
        model.learn(70)
        return {k: v for k, v in model.logger.name_to_value.items() if k.startswith(("efe/", "behavior/"))}

    assert first_losses() == first_losses()


def test_bad_arguments_say_what_is_expected():
    with pytest.raises(ValueError, match=r"\['use_crspp'\] switch R-AIF's parts; DAIVPG has none"):
        DAIVPG("MultiCamPolicy", ENV_ID, use_crspp=True, **FAST)
    with pytest.raises(ValueError, match=r"\['use_ig'\] switch R-AIF's parts; HimstAIF has none"):
        HimstAIF("MultiCamPolicy", ENV_ID, policy_kwargs=dict(use_ig=True), **FAST)
    DAIVPG("MultiCamPolicy", ENV_ID, policy_kwargs=dict(use_crspp=False), **FAST)  # what it is anyway
    with pytest.raises(ValueError, match="epistemic must be one of"):
        HimstAIF("MultiCamPolicy", ENV_ID, epistemic="mse", **FAST)
    with pytest.raises(ValueError, match="efe_precision must be positive"):
        DAIVPG("MultiCamPolicy", ENV_ID, efe_precision=0.0, **FAST)
    with pytest.raises(ValueError, match=r"\['efe_precision'\] are DAIVPG arguments, not policy_kwargs"):
        DAIVPG("MultiCamPolicy", ENV_ID, policy_kwargs=dict(efe_precision=3.0), **FAST)
    with pytest.raises(ValueError, match=r"\['gamma'\] are HimstAIF arguments, not policy_kwargs"):
        HimstAIF("MultiCamPolicy", ENV_ID, policy_kwargs=dict(discount=0.5), **FAST)
    with pytest.raises(ValueError, match="unknown policy_kwargs"):
        DAIVPG("MultiCamPolicy", ENV_ID, policy_kwargs=dict(not_a_field=1), **FAST)
    model = DAIVPG("MultiCamPolicy", ENV_ID, **FAST)
    obs, _ = gym.make(ENV_ID).reset(seed=0)
    with pytest.raises(ValueError, match="preferred images need the CRSPP model"):
        model.preferred_images(obs[None])


# ------------------------------------------------------------------------------ learning
def test_G_fits_the_replayed_step_costs():
    """With gamma near 0, G(s_t, a_t) must regress the replayed -r - e: after a short run its error
    on a fresh batch is well below the untrained value's (which predicts 0)."""
    model = DAIVPG(
        "MultiCamPolicy", ENV_ID, seed=0, gamma=1e-3, critic_lr=1e-3, **{**FAST, "train_ratio": 16}
    )

    def value_error():
        th.manual_seed(1)
        samples = model.replay_buffer.sample(8, 8)
        policy = model.policy
        with th.no_grad():
            _, post, _ = policy.world_model.loss(samples)
        _, _, metrics = policy.behavior.losses(
            policy.world_model.get_feat(post),
            samples.action,
            samples.reward,
            samples.cont,
            samples.is_first,
            epistemic_value(post["logits"], policy.world_model.rssm.prior_logits(post["deter"]), "kl"),
            gamma=1e-3,
            precision=1.0,
            epistemic_scale=1.0,
        )
        return metrics["efe/td_error"].item()

    model.learn(64)
    untrained = value_error()
    model.learn(420, reset_num_timesteps=False)
    assert model._n_updates_done > 200
    trained = value_error()
    print(f"|G - target|: untrained {untrained:.3f}, trained {trained:.3f}")
    assert trained < 0.5 * untrained
