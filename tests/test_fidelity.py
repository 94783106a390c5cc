"""Learning signals as the paper and the authors' code define them (each test failed before the fix).

Self-revision's negative part (Algorithm 1) is tested value by value in ``test_self_revision.py``
and, on stored rows, in ``test_dual_buffer.py``.
"""

import math

import gymnasium as gym
import pytest
import torch

import sb3_raif  # noqa: F401
from sb3_raif import RAIF
from sb3_raif.common.buffers import SequenceReplayBuffer, SequenceSamples
from sb3_raif.common.distributions import BoundedNormal, BoundedTanhNormal
from sb3_raif.common.dual_buffer import DualSequenceReplayBuffer
from sb3_raif.common.presets import get_preset
from sb3_raif.raif.behavior import Actor
from sb3_raif.raif.preference import CRSPP
from sb3_raif.raif.world_model import WorldModel

DEBUG = get_preset("debug")
AUTHORS_ACTOR = DEBUG.replace(actor_dist="normal")
ENV_ID = "sb3_raif/PixelMountainCar-v0"


# ------------------------------------------------------------------ actor distribution (eq. 10)
def _actor_with_mean(mean: float, preset=DEBUG, action_dim: int = 1) -> tuple[Actor, torch.Tensor]:
    """An actor whose distribution has mode ``mean`` on every input (output layer: bias only)."""
    torch.manual_seed(0)
    actor = Actor(8, action_dim, preset)
    with torch.no_grad():
        actor.net.out.weight.zero_()
        actor.net.out.bias.zero_()
        actor.net.out.bias[:action_dim] = math.atanh(mean)
    return actor, torch.randn(16, 8)


def _refresh_grad_norm(actor: Actor, feat: torch.Tensor, action: float) -> float:
    """Gradient norm of eq. 10's actor-refresh term ``-0.5 * log pi(a* | s)`` for one action."""
    actor.zero_grad(set_to_none=True)
    replayed = torch.full((feat.shape[0], 1), action)
    loss = -(0.5 * actor(feat).log_prob(replayed)).mean()
    loss.backward()
    grads = [p.grad.flatten() for p in actor.parameters() if p.grad is not None]
    norm = float(torch.linalg.vector_norm(torch.cat(grads)))
    assert math.isfinite(loss.item()) and math.isfinite(norm)
    return norm


def test_default_actor_is_the_papers_tanh_normal():
    """The paper's "tanh-normalized" Gaussian sample (docs/raif.md has the measurements)."""
    actor, feat = _actor_with_mean(0.3)
    dist = actor(feat)
    assert DEBUG.actor_dist == "tanh_normal" and isinstance(dist, BoundedTanhNormal)
    torch.testing.assert_close(dist.mode(), torch.full((16, 1), 0.3), atol=1e-2, rtol=0)
    samples = dist.sample()
    assert (samples.abs() < 1).all()


def test_authors_actor_option_is_a_normal_of_tanh_mean():
    actor, feat = _actor_with_mean(0.3, AUTHORS_ACTOR)
    dist = actor(feat)
    assert isinstance(dist, BoundedNormal)
    torch.testing.assert_close(dist.mode(), torch.full((16, 1), 0.3), atol=1e-2, rtol=0)
    assert ((dist.std >= DEBUG.actor_min_std) & (dist.std <= DEBUG.actor_max_std)).all()
    # Exact Gaussian entropy (the bonus of eq. 10) and density.
    reference = torch.distributions.Normal(dist.mean, dist.std)
    torch.testing.assert_close(dist.entropy(), reference.entropy().sum(-1))
    action = torch.full((16, 1), 1.0)
    torch.testing.assert_close(dist.log_prob(action), reference.log_prob(action).sum(-1))


@pytest.mark.parametrize("bound", [1.0, -1.0])
def test_refresh_on_saturated_expert_actions_is_no_steeper_than_inside(bound):
    # Mode 0.3 * bound: the bound is 0.7 away, and so is the interior action 0.3 * bound - 0.7 * bound.
    actor, feat = _actor_with_mean(0.3 * bound, AUTHORS_ACTOR)
    at_bound = _refresh_grad_norm(actor, feat, bound)
    inside = _refresh_grad_norm(actor, feat, -0.4 * bound)
    assert at_bound <= inside * (1 + 1e-4), (at_bound, inside)


def test_tanh_normal_scores_bounds_through_atanh():
    """What the authors' distribution avoids: a saturated action is far steeper than an interior one."""
    actor, feat = _actor_with_mean(0.3)
    assert isinstance(actor(feat), BoundedTanhNormal)
    assert _refresh_grad_norm(actor, feat, 1.0) > 5 * _refresh_grad_norm(actor, feat, -0.4)


def test_acting_clips_samples_to_the_bounds():
    actor, feat = _actor_with_mean(0.95, AUTHORS_ACTOR)
    samples = actor(feat.repeat(64, 1)).sample()
    assert (samples.abs() > 1).any(), "Normal(tanh(mean), std) samples leave the bounds"
    acted = actor.act(feat.repeat(64, 1))
    assert acted.abs().max() <= 1.0


def test_unknown_actor_dist_is_refused():
    with pytest.raises(ValueError, match="actor_dist"):
        DEBUG.replace(actor_dist="beta")


def test_unknown_critic_loss_is_refused():
    with pytest.raises(ValueError, match=r"critic_loss must be one of \('twohot', 'mse'\)"):
        DEBUG.replace(critic_loss="huber")


# ------------------------------------------------------------------ CRSPP's KL term (eq. 5)
def _crspp_kl_term(average: str, positive_steps: int) -> float:
    # Free bits far above any KL: every step's balanced KL is exactly 0.5 * 100 + 0.1 * 100 = 60.
    preset = DEBUG.replace(free_bits=100.0, crspp_kl_average=average)
    torch.manual_seed(0)
    crspp = CRSPP(12, preset)
    batch, length = 3, 4
    embed = torch.randn(batch, length, 12)
    is_first = torch.zeros(batch, length)
    is_first[:, 0] = 1
    rho = torch.zeros(batch, length)
    rho.view(-1)[:positive_steps] = 0.5
    wm_post = {
        "deter": torch.randn(batch, length, preset.deter),
        "stoch": torch.zeros(batch, length, preset.stoch, preset.classes),
    }
    _, _, metrics = crspp.loss(embed, is_first, wm_post, rho)
    return metrics["crspp/kl"]


def test_crspp_kl_is_averaged_over_the_whole_batch():
    assert _crspp_kl_term("batch", 1) == pytest.approx(60.0 / 12)
    assert _crspp_kl_term("batch", 6) == pytest.approx(60.0 * 6 / 12)
    assert _crspp_kl_term("batch", 0) == 0.0


def test_crspp_kl_positive_average_is_an_option():
    assert _crspp_kl_term("positive", 1) == pytest.approx(60.0)
    assert _crspp_kl_term("positive", 6) == pytest.approx(60.0)


# ------------------------------------------------------------------ IG scale (eq. 13 in G)
def test_ig_scale_defaults_to_the_authors_one_over_sqrt_stoch():
    assert get_preset("tiny").info_gain_scale == pytest.approx(1 / math.sqrt(32))
    assert get_preset("medium").info_gain_scale == pytest.approx(1 / 6)
    assert DEBUG.info_gain_scale == pytest.approx(0.5)
    assert DEBUG.replace(stoch=16).info_gain_scale == pytest.approx(0.25), "follows stoch"
    assert DEBUG.replace(ig_scale=1.0).info_gain_scale == 1.0


@pytest.mark.parametrize("ig_scale, factor", [(None, 0.5), (1.0, 1.0)])
def test_objective_subtracts_the_scaled_information_gain(ig_scale, factor):
    model = RAIF(
        "MultiCamPolicy",
        ENV_ID,
        preset="debug",
        use_crspp=False,
        fused_kernels=False,
        learning_starts=64,
        buffer_size=1000,
        preset_kwargs=dict(ig_scale=ig_scale, ig_transition="entering"),
        seed=0,
    )
    policy = model.policy
    horizon, n = 3, 5
    feat = torch.randn(horizon + 1, n, policy.world_model.feat_dim)
    action = torch.rand(horizon, n, policy.action_dim) * 2 - 1
    traj = {"feat": feat, "action": action, "reward": torch.zeros(horizon, n)}
    objective = policy.objective_fn(None)
    torch.manual_seed(3)
    g = objective(traj)
    torch.manual_seed(3)
    ig = policy.info_gain.info_gain(feat[:-1], action, fused=False)
    torch.testing.assert_close(g, -factor * ig)


def _ig_policy(**preset_kwargs):
    return RAIF(
        "MultiCamPolicy", ENV_ID, preset="debug", fused_kernels=False, learning_starts=64,
        buffer_size=1000, preset_kwargs=preset_kwargs, seed=0,
    ).policy  # fmt: skip


def test_information_gain_scores_the_transition_leaving_each_imagined_state():
    """The authors' ``igfn``: rows 1..H of the imagined (deter, stoch, action), ``a_H`` drawn at s_H."""
    policy = _ig_policy()
    assert policy.preset.ig_transition == "leaving"
    horizon, n = 3, 5
    feat = torch.randn(horizon + 1, n, policy.world_model.feat_dim)
    action = torch.rand(horizon, n, policy.action_dim) * 2 - 1
    seen = {}
    real = policy.info_gain.info_gain

    def spy(f, a, **kwargs):
        seen.update(feat=f, action=a)
        return real(f, a, **kwargs)

    policy.info_gain.info_gain = spy
    torch.manual_seed(5)
    policy.objective_fn(None)({"feat": feat, "action": action, "reward": torch.zeros(horizon, n)})
    torch.manual_seed(5)
    last = policy.behavior.actor(feat[-1]).rsample()
    torch.testing.assert_close(seen["feat"], feat[1:])
    torch.testing.assert_close(seen["action"], torch.cat([action[1:], last[None]]))


def test_entering_transition_is_the_earlier_option():
    policy = _ig_policy(ig_transition="entering")
    feat, action = torch.randn(4, 2, policy.world_model.feat_dim), torch.rand(3, 2, policy.action_dim)
    got_feat, got_action = policy._info_gain_inputs({"feat": feat, "action": action})
    assert got_feat is not None and torch.equal(got_feat, feat[:-1]) and torch.equal(got_action, action)


def test_the_actor_learns_from_the_information_gain_of_its_last_action():
    """With ``"leaving"`` the IG of (s_H, a_H) reaches the actor through the reparameterised a_H."""
    policy = _ig_policy()
    feat = torch.randn(3, 4, policy.world_model.feat_dim)
    action = torch.rand(2, 4, policy.action_dim) * 2 - 1
    policy.behavior.actor.zero_grad()
    # the features and the replayed actions carry no gradient: a_H's path is the only one left
    f, a = policy._info_gain_inputs({"feat": feat, "action": action})
    policy.info_gain.info_gain(f, a).sum().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.behavior.actor.parameters())


@pytest.mark.parametrize("weighted", [False, True])
def test_world_model_entropy_term_is_subtracted_after_the_weighting(weighted):
    """The authors' actor loss: ``(-adv - eta H[pi]) * sg(weight)``, then ``- zeta H[p]`` unweighted."""
    from sb3_raif.raif.behavior import Behavior

    preset = DEBUG.replace(state_entropy_weighted=weighted)
    beh = Behavior(preset, 12, 1)
    h, n = 3, 4
    ret, value = torch.randn(h, n), torch.randn(h + 1, n)
    logits = torch.randn(h, n, preset.stoch, preset.classes)
    policy_entropy = torch.rand(h, n)
    weight = torch.zeros(h + 1, n)  # nothing weighted survives
    scale = torch.tensor(2.0)
    _, prior_entropy, loss = beh._actor_loss(ret, value, scale, logits, policy_entropy, weight, preset.unimix)
    expected = 0.0 if weighted else -preset.state_entropy * prior_entropy.mean()
    torch.testing.assert_close(loss, torch.as_tensor(expected, dtype=loss.dtype))


def test_information_gain_members_predict_a_tanh_mean():
    """The authors' ``Dist('normal')``: ``Normal(tanh(out), std)``; the linear mean is the option."""
    from sb3_raif.raif.info_gain import InfoGainEnsemble

    preset = DEBUG.replace(stoch=4, classes=4)
    torch.manual_seed(0)
    ens = InfoGainEnsemble(10, 1, 16, preset, mean_act=preset.ig_mean_act)
    with torch.no_grad():
        ens.b_mean.fill_(5.0)  # far outside (-1, 1) before the squash
    mean, _ = ens(torch.randn(7, 10), torch.randn(7, 1))
    assert ens.mean_act == "tanh" and mean.abs().max() < 1.0
    linear = InfoGainEnsemble(10, 1, 16, preset, mean_act="identity")
    linear.load_state_dict(ens.state_dict())
    raw, _ = linear(torch.randn(7, 10), torch.randn(7, 1))
    assert raw.min() > 1.0, "the option keeps the linear head"
    with pytest.raises(ValueError, match="mean_act"):
        InfoGainEnsemble(10, 1, 16, preset, mean_act="relu")


def test_crspp_starts_from_the_world_models_initial_state():
    """The authors' CRSPP shares the world model's RSSM module, so its ``initial`` too."""
    policy = _ig_policy()
    with torch.no_grad():
        policy.world_model.rssm.initial_deter.uniform_(-1.0, 1.0)
    wm_init, crspp_init = policy.world_model.rssm.initial(3), policy.crspp.initial(3)
    for key in ("deter", "stoch", "logits"):
        torch.testing.assert_close(crspp_init[key], wm_init[key])
    assert not any(k.startswith("_initial_model") for k in policy.crspp.state_dict()), "not a submodule"
    # the CRSPP loss trains that shared initial state (the authors' one optimiser does too)
    embed = torch.randn(2, 4, policy.world_model.encoder.out_dim)
    first = torch.zeros(2, 4)
    first[:, 0] = 1.0
    post, _ = policy.crspp.observe(embed, first)
    post["deter"].sum().backward()
    assert policy.world_model.rssm.initial_deter.grad is not None
    own = _ig_policy(crspp_initial="own")
    with torch.no_grad():
        own.world_model.rssm.initial_deter.uniform_(-1.0, 1.0)
    assert not torch.allclose(own.crspp.initial(3)["deter"], own.world_model.rssm.initial(3)["deter"])


def test_positive_buffer_holds_as_many_rows_as_the_normal_one():
    """The authors make M+ with the same ``replay_size`` as M; a smaller M+ is an option."""
    kwargs = dict(preset="debug", learning_starts=64, buffer_size=1000)
    assert RAIF("MultiCamPolicy", ENV_ID, **kwargs).replay_buffer.positive.buffer_size == 1000
    smaller = RAIF("MultiCamPolicy", ENV_ID, replay_buffer_kwargs=dict(positive_buffer_size=250), **kwargs)
    assert smaller.replay_buffer.positive.buffer_size == 250


def test_a_model_saved_before_the_authors_choices_keeps_the_earlier_ones():
    current = get_preset("tiny")
    state = dict(current.__dict__)
    for key in ("ig_mean_act", "ig_transition", "state_entropy_weighted", "crspp_initial"):
        state.pop(key)
    old = object.__new__(type(current))
    old.__setstate__(state)
    assert (old.ig_mean_act, old.ig_transition) == ("identity", "entering")
    assert (old.state_entropy_weighted, old.crspp_initial) == (True, "own")
    assert (current.ig_mean_act, current.ig_transition) == ("tanh", "leaving")
    assert (current.state_entropy_weighted, current.crspp_initial) == (False, "world_model")


# ------------------------------------------------------------------ image loss units (eq. 4)
def test_image_loss_is_summed_in_unit_pixel_units():
    torch.manual_seed(0)
    shape = (3, 16, 16)
    wm = WorldModel({"image": shape}, 1, DEBUG)
    batch, length = 2, 3
    images = torch.full((batch, length, *shape), 255, dtype=torch.uint8)  # 1.0 in [0, 1] units
    # The decoder works in [-1, 1]: 0 there is 0.5 in [0, 1] units, so each pixel costs 0.25.
    wm.decoder.decode_images = lambda feat: torch.zeros(feat.shape[0], *shape)
    is_first = torch.zeros(batch, length)
    is_first[:, 0] = 1
    zeros = torch.zeros(batch, length)
    samples = SequenceSamples(
        obs={"image": images},
        action=torch.zeros(batch, length, 1),
        reward=zeros,
        cont=torch.ones(batch, length),
        is_first=is_first,
        is_terminal=zeros,
        is_last=zeros,
        extras={},
    )
    _, _, metrics = wm.loss(samples)
    assert metrics["world_model/image_loss"] == pytest.approx(0.25 * math.prod(shape))


# ------------------------------------------------------------------ switched-off parts not built
def test_without_the_positive_buffer_the_plain_buffer_is_built():
    model = RAIF(
        "MultiCamPolicy",
        ENV_ID,
        preset="debug",
        learning_starts=64,
        buffer_size=1000,
        use_positive_buffer=False,
    )
    buffer = model.replay_buffer
    assert type(buffer) is SequenceReplayBuffer and not hasattr(buffer, "positive")
    assert {"rho", "refresh_weight", "is_expert", "is_success"} <= set(buffer.extra_keys)
    with_positive = RAIF("MultiCamPolicy", ENV_ID, preset="debug", learning_starts=64, buffer_size=1000)
    assert isinstance(with_positive.replay_buffer, DualSequenceReplayBuffer)
    assert buffer.memory_bytes() < with_positive.replay_buffer.memory_bytes()


def test_plain_buffer_learns_and_labels_episodes():
    env = gym.make(ENV_ID)
    model = RAIF(
        "MultiCamPolicy", env, preset="debug", learning_starts=64, train_ratio=8, buffer_size=1000,
        use_positive_buffer=False, seed=0,
    )  # fmt: skip
    model.learn(220)
    assert model.self_revision_callback.episodes >= 2
    assert model.replay_buffer.extras["rho"].min() == -1.0


def test_a_model_saved_before_these_fields_keeps_its_training_semantics():
    """A Preset pickled by an earlier version (no actor_dist, ...; discount / return_lambda names)."""
    import pickle

    current = get_preset("tiny")
    state = dict(current.__dict__)
    for key in (
        "actor_dist",
        "crspp_kl_average",
        "ig_scale",
        "ig_min_std",
        "ig_max_std",
        "ig_debias",
        "critic_loss",
    ):
        state.pop(key)
    state["discount"], state["return_lambda"] = state.pop("gamma"), state.pop("gae_lambda")
    state.update(model_lr=1e-4, train_ratio=64.0)  # fields that nothing read
    old = object.__new__(type(current))
    old.__setstate__(state)
    assert (old.actor_dist, old.crspp_kl_average, old.info_gain_scale) == ("tanh_normal", "positive", 1.0)
    assert old.image_loss_scale == 4.0 and old.gamma == current.gamma and old.gae_lambda == 0.95
    assert (old.ig_min_std, old.ig_max_std, old.ig_debias) == (0.1, 1.0, True)
    assert old.critic_loss == "twohot", "the critic every model before the option was trained with"
    assert not hasattr(old, "model_lr")
    assert pickle.loads(pickle.dumps(current)) == current, "a current preset round-trips unchanged"


def test_the_papers_critic_trains_saves_and_loads(tmp_path):
    model = RAIF(
        "MultiCamPolicy", ENV_ID, preset="debug", learning_starts=64, train_ratio=32, buffer_size=1000,
        seed=0, preset_kwargs={"critic_loss": "mse"},
    )  # fmt: skip
    model.learn(100)
    critic = model.policy.behavior.critic
    assert model._n_updates_done > 0 and critic.net.out.out_features == 1
    assert critic.net.out.weight.abs().sum() > 0, "trained away from its zero output layer"
    model.save(tmp_path / "m")
    loaded = RAIF.load(tmp_path / "m")
    assert loaded.policy.preset.critic_loss == "mse"
    for fast, restored in zip(critic.net.parameters(), loaded.policy.behavior.critic.net.parameters()):
        torch.testing.assert_close(fast, restored)


def test_a_loaded_model_rebuilds_from_its_saved_preset(tmp_path, monkeypatch):
    import sb3_raif.common.presets as presets

    model = RAIF("MultiCamPolicy", ENV_ID, preset="debug", learning_starts=64, buffer_size=1000, seed=0)
    model.save(tmp_path / "m")
    monkeypatch.setitem(presets.PRESETS, "debug", presets.PRESETS["debug"].replace(actor_dist="normal"))
    loaded = RAIF.load(tmp_path / "m")
    assert loaded.policy.preset.actor_dist == "tanh_normal", "the preset it was trained with, not today's"
    assert isinstance(
        loaded.policy.behavior.actor(torch.zeros(1, loaded.policy.world_model.feat_dim)), BoundedTanhNormal
    )
