"""The auxiliary preference decoder: it renders CRSPP's states and never changes the agent."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.logger import configure

import sb3_raif  # noqa: F401
from sb3_raif import RAIF
from sb3_raif.raif.visualization import preference_decoder

ENV_ID = "sb3_raif/PixelMountainCar-v0"
FAST = dict(preset="debug", learning_starts=64, train_ratio=32, buffer_size=5_000, seed=0)


def _learn(steps=96, **policy_kwargs):
    model = RAIF("MultiCamPolicy", ENV_ID, policy_kwargs=policy_kwargs, **FAST)
    model.set_logger(configure(None, ["csv"]))
    model.learn(steps)
    return model


def _agent_state(model):
    """Every parameter and buffer of the agent: world model, CRSPP, IG ensemble, actor, critic."""
    policy = model.policy
    modules = dict(wm=policy.world_model, crspp=policy.crspp, ig=policy.info_gain, beh=policy.behavior)
    return {f"{name}.{k}": v.clone() for name, m in modules.items() for k, v in m.state_dict().items()}


def test_the_agent_learns_exactly_as_without_the_decoder():
    with_decoder, without = _learn(preference_decoder=True), _learn(preference_decoder=False)
    assert with_decoder.policy.preference_decoder is not None and without.policy.preference_decoder is None
    assert with_decoder._n_updates_done == without._n_updates_done > 0
    a, b = _agent_state(with_decoder), _agent_state(without)
    assert a.keys() == b.keys()
    changed = [k for k in a if not torch.equal(a[k], b[k])]
    assert not changed, f"the decoder changed the agent: {changed[:5]}"
    logged = with_decoder.logger.name_to_value
    assert np.isfinite(logged["preference_decoder/image_loss"]) and "preference_decoder/grad_norm" in logged
    assert "preference_decoder/image_loss" not in without.logger.name_to_value


def test_the_decoder_trains_on_sg_crspp_features_only():
    model = RAIF("MultiCamPolicy", ENV_ID, policy_kwargs=dict(preference_decoder=True), **FAST)
    model.learn(64)  # fills the buffer, no update yet
    policy = model.policy
    before = [p.detach().clone() for p in policy.preference_decoder.parameters()]
    samples = model.replay_buffer.sample(model.batch_size, model.sequence_length)
    policy.train_world_model(samples)
    after = list(policy.preference_decoder.parameters())
    assert any(not torch.equal(x, y) for x, y in zip(before, after)), "the decoder stepped"
    # its loss reaches its own parameters only: no gradient into CRSPP or the world model
    out = {}
    _, post, _ = policy.world_model.loss(samples, embed_out=out)
    _, pref, _ = policy.crspp.loss(out["embed"], samples.is_first, post, samples.extras["rho"])
    for module in (policy.world_model, policy.crspp):
        module.zero_grad(set_to_none=True)
    loss, _ = policy._preference_decoder_loss(policy.crspp.get_feat(pref).detach(), out)
    loss.backward()
    assert all(p.grad is None for m in (policy.world_model, policy.crspp) for p in m.parameters())
    assert "preference_decoder_optimizer" in policy.optimizer_names()


def test_goal_images_decode_through_it_when_present(tmp_path):
    model = _learn(64 + 32, preference_decoder=True)
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=0)
    frames = [obs] + [env.step(env.action_space.sample())[0] for _ in range(4)]
    frames = np.stack(frames)
    auto = model.preferred_images(frames)["image"]
    assert np.array_equal(auto, model.preferred_images(frames, decoder="preference")["image"])
    assert not np.array_equal(auto, model.preferred_images(frames, decoder="world_model")["image"])
    assert preference_decoder(model.policy, "auto") is model.policy.preference_decoder
    with pytest.raises(ValueError, match="decoder must be one of"):
        model.preferred_images(frames, decoder="crspp")
    # saved and loaded with its weights and optimiser
    model.save(tmp_path / "m")
    loaded = RAIF.load(tmp_path / "m", env=env)
    assert loaded.policy.use_preference_decoder
    assert np.array_equal(loaded.preferred_images(frames)["image"], auto)


def test_it_is_on_by_default_where_crspp_is():
    assert RAIF("MultiCamPolicy", ENV_ID, **FAST).policy.preference_decoder is not None
    assert RAIF("MultiCamPolicy", ENV_ID, use_crspp=False, **FAST).policy.preference_decoder is None


#: a debug-preset RAIF saved (untrained) by main at 3d3084d, before the decoder was on by default
OLD_FILE = Path(__file__).parent / "data" / "raif_debug_saved_at_3d3084d.zip"


def test_a_file_saved_before_it_was_on_by_default_loads_without_it(tmp_path):
    old = RAIF.load(OLD_FILE, env=gym.make(ENV_ID))
    assert old.policy.preference_decoder is None and old.policy.crspp is not None
    # saved before preset_kwargs: none, and the preset it saved
    assert old.preset_kwargs == {} and old.policy.preset.name == "debug"
    old.learn(8)  # and it runs
    model = RAIF("MultiCamPolicy", ENV_ID, policy_kwargs=dict(preference_decoder=False), **FAST)
    # what such a file holds: policy_kwargs without the key, no decoder weights
    del model.policy_kwargs["preference_decoder"]
    model.save(tmp_path / "old")
    loaded = RAIF.load(tmp_path / "old")
    assert loaded.policy.preference_decoder is None
    assert loaded.policy_kwargs["preference_decoder"] is False
    assert RAIF.load(tmp_path / "old").policy.preference_decoder is None
    # a new file names it either way
    RAIF("MultiCamPolicy", ENV_ID, **FAST).save(tmp_path / "new")
    assert RAIF.load(tmp_path / "new").policy.preference_decoder is not None


def test_without_it_the_world_models_decoder_renders_and_preference_is_refused():
    model = RAIF("MultiCamPolicy", ENV_ID, policy_kwargs=dict(preference_decoder=False), **FAST)
    assert preference_decoder(model.policy) is model.policy.world_model.decoder
    with pytest.raises(ValueError, match="preference_decoder=True"):
        preference_decoder(model.policy, "preference")
    with pytest.raises(ValueError, match="needs use_crspp=True"):
        RAIF("MultiCamPolicy", ENV_ID, use_crspp=False, policy_kwargs=dict(preference_decoder=True), **FAST)


def _decoder_inputs(model):
    """CRSPP features and converted targets of one replayed batch, as the update computes them."""
    policy = model.policy
    samples = model.replay_buffer.sample(model.batch_size, model.sequence_length)
    out = {}
    with torch.no_grad():
        _, post, _ = policy.world_model.loss(samples, embed_out=out)
        _, pref, _ = policy.crspp.loss(out["embed"], samples.is_first, post, samples.extras["rho"])
    return policy.crspp.get_feat(pref), out


@pytest.mark.parametrize("stride", [1, 3, 4])
def test_the_stride_trains_on_every_kth_step_of_each_sequence(stride):
    model = RAIF(
        "MultiCamPolicy",
        ENV_ID,
        policy_kwargs=dict(preference_decoder=True, preference_decoder_stride=stride),
        **FAST,
    )
    model.learn(64)
    feat, out = _decoder_inputs(model)
    batch, steps = feat.shape[:2]
    seen = []
    decode = model.policy.preference_decoder.decode_images
    model.policy.preference_decoder.decode_images = lambda x: seen.append(x) or decode(x)
    loss, _ = model.policy._preference_decoder_loss(feat, out)
    kept = list(range(0, steps, stride))
    assert torch.equal(seen[0], feat[:, kept].reshape(-1, feat.shape[-1]))
    # the same loss as the decoder's reconstruction loss on those rows alone
    images = out["images"].unflatten(0, (batch, steps))[:, kept].flatten(0, 1)
    model.policy.preference_decoder_stride = 1
    expected, _ = model.policy._preference_decoder_loss(feat[:, kept], {"images": images})
    assert torch.allclose(loss, expected)


@pytest.mark.parametrize("stride", [0, -2, 1.5, True, "4"])
def test_the_stride_must_be_a_positive_int(stride):
    with pytest.raises(ValueError, match="preference_decoder_stride must be an int >= 1"):
        RAIF("MultiCamPolicy", ENV_ID, policy_kwargs=dict(preference_decoder_stride=stride), **FAST)


def test_the_stride_is_saved(tmp_path):
    model = RAIF(
        "MultiCamPolicy",
        ENV_ID,
        policy_kwargs=dict(preference_decoder=True, preference_decoder_stride=2),
        **FAST,
    )
    model.save(tmp_path / "m")
    assert RAIF.load(tmp_path / "m").policy.preference_decoder_stride == 2
