"""World model: observation specs, RSSM shapes and is_first resets, KL free bits, loss, training."""

import numpy as np
import pytest
import torch
from gymnasium import spaces

from sb3_raif.common.buffers import SequenceSamples
from sb3_raif.common.distributions import OneHotDist, kl_categorical
from sb3_raif.common.presets import get_preset
from sb3_raif.raif.world_model import (
    RSSM,
    WorldModel,
    flatten_states,
    observation_shapes_from_space,
    reconstruction_loss,
    sample_onehot,
)

B, T, A = 3, 6, 2
PRESET = get_preset("debug")

IMAGE = spaces.Box(0, 255, (3, 64, 64), np.uint8)
SPACES = {
    "CnnPolicy": IMAGE,
    "MultiCamPolicy": spaces.Dict(
        {
            "front": IMAGE,
            "side": IMAGE,
            "top": IMAGE,
            "proprio": spaces.Box(-np.inf, np.inf, (5,), np.float32),
        }
    ),
    "MlpPolicy": spaces.Box(-1.0, 1.0, (7,), np.float32),
}


def make_samples(shapes, batch=B, length=T, seed=0):
    gen = torch.Generator().manual_seed(seed)
    obs = {}
    for key, shape in shapes.items():
        if len(shape) == 3:
            obs[key] = torch.randint(0, 256, (batch, length, *shape), dtype=torch.uint8, generator=gen)
        else:
            obs[key] = torch.randn(batch, length, *shape, generator=gen)
    is_first = torch.zeros(batch, length)
    is_first[:, 0] = 1.0
    is_first[0, length // 2] = 1.0  # an episode boundary inside a window
    action = torch.rand(batch, length, A, generator=gen) * 2 - 1
    action[is_first.bool()] = 0.0
    is_terminal = torch.zeros(batch, length)
    is_terminal[0, length // 2 - 1] = 1.0
    if len(obs) == 1:
        obs = next(iter(obs.values()))
    return SequenceSamples(
        obs=obs,
        action=action,
        reward=torch.randn(batch, length, generator=gen),
        cont=1.0 - is_terminal,
        is_first=is_first,
        is_terminal=is_terminal,
        is_last=is_terminal.clone(),
        extras={},
    )


@pytest.fixture
def deterministic_latents(monkeypatch):
    """Replace latent sampling by the mode so that runs can be compared exactly."""
    monkeypatch.setattr(
        RSSM, "_sample", lambda self, logits, sample=True: OneHotDist(logits, self.unimix).mode()
    )


# ------------------------------------------------------------------ observation spec
def test_observation_shapes_from_space():
    assert observation_shapes_from_space(SPACES["CnnPolicy"]) == {"image": (3, 64, 64)}
    assert observation_shapes_from_space(SPACES["MlpPolicy"]) == {"vector": (7,)}
    multi = observation_shapes_from_space(SPACES["MultiCamPolicy"])
    assert multi == {"front": (3, 64, 64), "proprio": (5,), "side": (3, 64, 64), "top": (3, 64, 64)}


@pytest.mark.parametrize(
    ("space", "match"),
    [
        (spaces.Discrete(3), "Unsupported observation space Discrete"),
        (spaces.Box(0.0, 1.0, (3, 64, 64), np.float32), "must be uint8"),
        (spaces.Box(0, 255, (64, 64, 3), np.uint8), "channels-last"),
        (spaces.Box(0.0, 1.0, (4, 4), np.float32), "Unsupported Box observation shape"),
        (spaces.Dict({"a": spaces.Dict({"b": IMAGE})}), "Unsupported observation 'a'"),
        (spaces.Dict({"a": spaces.Discrete(2)}), "expected a Box image"),
    ],
)
def test_observation_shapes_errors(space, match):
    with pytest.raises(ValueError, match=match):
        observation_shapes_from_space(space)


def test_world_model_rejects_bad_shapes():
    with pytest.raises(ValueError, match="expected"):
        WorldModel({"x": (2, 3)}, A, PRESET)


# ------------------------------------------------------------------ RSSM
@pytest.mark.parametrize("policy", list(SPACES))
def test_loss_shapes_and_metrics(policy):
    shapes = observation_shapes_from_space(SPACES[policy])
    wm = WorldModel(shapes, A, PRESET)
    samples = make_samples(shapes)
    loss, post, metrics = wm.loss(samples)
    assert loss.shape == () and torch.isfinite(loss)
    assert post["deter"].shape == (B, T, PRESET.deter)
    assert post["stoch"].shape == (B, T, PRESET.stoch, PRESET.classes)
    assert post["logits"].shape == (B, T, PRESET.stoch, PRESET.classes)
    torch.testing.assert_close(post["stoch"].sum(-1), torch.ones(B, T, PRESET.stoch))  # one-hot
    assert wm.get_feat(post).shape == (B, T, wm.feat_size)
    expected = {
        "world_model/reward_loss",
        "world_model/cont_loss",
        "world_model/kl_dyn",
        "world_model/kl_rep",
        "world_model/kl",
        "world_model/post_entropy",
        "world_model/prior_entropy",
        "world_model/loss",
    }
    if wm.image_keys:
        expected.add("world_model/image_loss")
    if wm.vector_keys:
        expected.add("world_model/vector_loss")
    assert set(metrics) == expected
    assert all(isinstance(v, float) and np.isfinite(v) for v in metrics.values())
    assert metrics["world_model/loss"] == pytest.approx(loss.item(), rel=1e-5)
    # acting path: one step of (N, ...) observations
    obs = (
        samples.obs[:, 0]
        if isinstance(samples.obs, torch.Tensor)
        else {k: v[:, 0] for k, v in samples.obs.items()}
    )
    embed = wm.encode_obs(obs)
    assert embed.shape == (B, wm.encoder.out_dim)
    post1, prior1 = wm.rssm.obs_step(None, torch.zeros(B, A), embed, torch.ones(B))
    assert post1["deter"].shape == (B, PRESET.deter) and prior1["stoch"].shape == (
        B,
        PRESET.stoch,
        PRESET.classes,
    )
    decoded = wm.decode(post1)
    assert set(decoded) == set(shapes)


def test_preprocess():
    wm = WorldModel({"image": (3, 32, 32)}, A, PRESET)
    img = torch.zeros(2, 3, 32, 32, dtype=torch.uint8)
    assert wm.preprocess(img)["image"] is img
    assert set(wm.preprocess({"image": img, "extra": img})) == {"image"}
    multi = WorldModel({"a": (3, 32, 32), "v": (2,)}, A, PRESET)
    with pytest.raises(TypeError, match="dict observation"):
        multi.preprocess(img)
    with pytest.raises(KeyError, match="lacks keys"):
        multi.preprocess({"a": img})


def test_obs_step_resets_at_is_first(deterministic_latents):
    torch.manual_seed(0)
    rssm = RSSM(A, 10, PRESET)
    n = 4
    embed = torch.randn(n, 10)

    def random_state():
        logits = torch.randn(n, PRESET.stoch, PRESET.classes)
        return {"deter": torch.randn(n, PRESET.deter), "stoch": OneHotDist(logits).mode(), "logits": logits}

    is_first = torch.tensor([1.0, 1.0, 0.0, 1.0])
    post_a, prior_a = rssm.obs_step(random_state(), torch.randn(n, A), embed, is_first)
    post_b, prior_b = rssm.obs_step(random_state(), torch.randn(n, A), embed, is_first)
    # reference: the initial state with a zero action, no reset needed
    post_i, prior_i = rssm.obs_step(rssm.initial(n), torch.zeros(n, A), embed, torch.zeros(n))
    rows = is_first.bool()
    for key in ("deter", "logits", "stoch"):
        torch.testing.assert_close(post_a[key][rows], post_b[key][rows])
        torch.testing.assert_close(post_a[key][rows], post_i[key][rows])
        torch.testing.assert_close(prior_a[key][rows], prior_i[key][rows])
    assert not torch.allclose(post_a["deter"][~rows], post_b["deter"][~rows])
    post_none, _ = rssm.obs_step(None, torch.randn(n, A), embed)
    torch.testing.assert_close(post_none["deter"], post_i["deter"])


def test_observe_matches_obs_step_loop_and_resets_mid_window(deterministic_latents):
    torch.manual_seed(0)
    rssm = RSSM(A, 10, PRESET)
    embed = torch.randn(B, T, 10)
    action = torch.randn(B, T, A) * 2  # beyond the clip, so the clipping is exercised too
    is_first = torch.zeros(B, T)
    is_first[:, 0] = 1
    is_first[1, 3] = 1
    post, prior = rssm.observe(embed, action, is_first)
    state = None
    for t in range(T):
        p_t, q_t = rssm.obs_step(state, action[:, t], embed[:, t], is_first[:, t])
        for key in ("deter", "stoch", "logits"):
            torch.testing.assert_close(post[key][:, t], p_t[key])
            torch.testing.assert_close(prior[key][:, t], q_t[key])
        state = p_t
    # row 1 restarted at t=3: identical to filtering its tail as a fresh sequence
    tail, _ = rssm.observe(embed[1:2, 3:], action[1:2, 3:], is_first[1:2, 3:])
    torch.testing.assert_close(post["deter"][1:2, 3:], tail["deter"])


def test_initial_state():
    rssm = RSSM(A, 10, PRESET)
    init = rssm.initial(5)
    assert init["deter"].shape == (5, PRESET.deter) and torch.all(init["deter"] == 0)  # tanh(0)
    torch.testing.assert_close(init["stoch"].sum(-1), torch.ones(5, PRESET.stoch))
    zeros = RSSM(A, 10, get_preset("debug", rssm_initial="zeros")).initial(2)
    assert all(torch.all(v == 0) for v in zeros.values())
    assert not any(
        n.startswith("initial")
        for n, _ in RSSM(A, 10, get_preset(PRESET, rssm_initial="zeros")).named_parameters()
    )


def test_kl_free_bits_clip():
    rssm = RSSM(A, 10, PRESET)
    shape = (4, 5, PRESET.stoch, PRESET.classes)
    # equal distributions: KL = 0 < free bits, so both terms sit at the clip with zero gradient
    logits = torch.randn(shape)
    post = {"logits": logits.clone().requires_grad_(True)}
    prior = {"logits": logits.clone().requires_grad_(True)}
    loss, terms = rssm.kl_loss(post, prior, free_bits=1.0, dyn_scale=0.5, rep_scale=0.1)
    assert loss.item() == pytest.approx(0.6)
    assert terms["dyn"].item() == pytest.approx(1.0) and terms["kl"].item() == pytest.approx(0.0, abs=1e-6)
    loss.backward()
    assert torch.all(post["logits"].grad == 0) and torch.all(prior["logits"].grad == 0)
    # far apart: no clipping, dyn trains only the prior and rep only the posterior
    post = {"logits": (torch.randn(shape) * 5).requires_grad_(True)}
    prior = {"logits": (torch.randn(shape) * 5).requires_grad_(True)}
    kl = kl_categorical(post["logits"], prior["logits"], PRESET.unimix)
    assert kl.min() > 1.0
    loss, terms = rssm.kl_loss(post, prior, free_bits=1.0, dyn_scale=0.5, rep_scale=0.1)
    torch.testing.assert_close(loss, 0.6 * kl.mean())
    loss.backward()
    g_prior = torch.autograd.grad(0.5 * kl.mean(), prior["logits"], retain_graph=True)[0]
    g_post = torch.autograd.grad(0.1 * kl.mean(), post["logits"])[0]
    torch.testing.assert_close(prior["logits"].grad, g_prior)
    torch.testing.assert_close(post["logits"].grad, g_post)
    # a per-step clip: one step below, one above free bits
    big = {"logits": torch.tensor([[[0.0, 0.0]], [[10.0, -10.0]]])}
    ref = {"logits": torch.zeros(2, 1, 2)}
    _, terms = rssm.kl_loss(big, ref, free_bits=0.1, dyn_scale=1.0, rep_scale=0.0)
    raw = kl_categorical(big["logits"], ref["logits"], PRESET.unimix)
    assert terms["dyn"].item() == pytest.approx(((0.1 + raw[1]) / 2).item())


@pytest.mark.parametrize("policy", ["CnnPolicy", "MultiCamPolicy"])
def test_gradients_reach_every_parameter(policy):
    torch.manual_seed(0)
    shapes = observation_shapes_from_space(SPACES[policy])
    wm = WorldModel(shapes, A, get_preset("debug", free_bits=0.0))
    loss, _, _ = wm.loss(make_samples(shapes))
    loss.backward()
    for name, param in wm.named_parameters():
        assert param.grad is not None, name
        assert torch.isfinite(param.grad).all(), name
        # The reward head's output layer starts at zero (DreamerV3), so the layers behind it get no
        # gradient on the first step; everything else must.
        if not name.startswith("reward_head.hidden"):
            assert param.grad.abs().sum() > 0, name


def test_adam_steps_reduce_loss():
    torch.manual_seed(0)
    shapes = {"image": (3, 32, 32), "vector": (4,)}
    wm = WorldModel(shapes, A, PRESET)
    samples = make_samples(shapes, batch=4, length=8)
    # learnable images: one fixed pattern whose brightness varies per row
    ramp = torch.linspace(0, 1, 32 * 32).reshape(1, 1, 1, 32, 32)
    pattern = ramp * torch.tensor([1.0, 0.5, 0.2]).reshape(1, 1, 3, 1, 1)
    bright = torch.rand(4, 8, 1, 1, 1, generator=torch.Generator().manual_seed(1))
    samples.obs["image"] = (255 * pattern * bright).to(torch.uint8)
    opt = torch.optim.Adam(wm.parameters(), lr=3e-3)
    losses, reward_losses = [], []
    for _ in range(25):
        loss, _, metrics = wm.loss(samples)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(loss.item())
        reward_losses.append(metrics["world_model/reward_loss"])
    assert np.mean(losses[-3:]) < 0.5 * np.mean(losses[:3])
    assert np.mean(reward_losses[-3:]) < 0.95 * np.mean(reward_losses[:3])


def test_flatten_states():
    states = {"deter": torch.zeros(2, 3, 5), "stoch": torch.zeros(2, 3, 4, 4)}
    flat = flatten_states(states)
    assert flat["deter"].shape == (6, 5) and flat["stoch"].shape == (6, 4, 4)


def test_sample_onehot_distribution_and_gradient():
    torch.manual_seed(0)
    logits = torch.tensor([[2.0, 0.0, -1.0, -30.0]]).expand(40000, 1, 4).clone().requires_grad_(True)
    dist = OneHotDist(logits, unimix=0.01)
    sample = sample_onehot(dist)
    assert sample.shape == logits.shape
    torch.testing.assert_close(sample.detach().sum(-1), torch.ones(40000, 1))
    freq = sample.detach().mean(0)[0]
    torch.testing.assert_close(freq, dist.probs[0, 0].detach(), atol=0.01, rtol=0.0)
    assert freq[-1] > 0  # the unimix floor keeps every class reachable
    # straight-through: the gradient is that of the probabilities
    weights = torch.randn(4)
    (sample * weights).sum().backward()
    grad_st = logits.grad.clone()
    logits.grad = None
    (OneHotDist(logits, unimix=0.01).probs * weights).sum().backward()
    torch.testing.assert_close(grad_st, logits.grad)


def test_obs_step_acting_contract():
    """The policy keeps only deter/stoch (zeros at start) and acts deterministically with sample=False."""
    wm = WorldModel({"image": (3, 32, 32)}, A, PRESET)
    n = 3
    prev = {"deter": torch.zeros(n, PRESET.deter), "stoch": torch.zeros(n, PRESET.stoch, PRESET.classes)}
    embed = wm.encode_obs(torch.randint(0, 256, (n, 3, 32, 32), dtype=torch.uint8))
    runs = [wm.rssm.obs_step(prev, torch.zeros(n, A), embed, torch.ones(n), sample=False) for _ in range(2)]
    for key in ("deter", "stoch", "logits"):
        torch.testing.assert_close(runs[0][0][key], runs[1][0][key])
    post = runs[0][0]
    torch.testing.assert_close(post["stoch"], OneHotDist(post["logits"]).mode())
    # no reset: the zero state is used as is
    post2, _ = wm.rssm.obs_step(prev, torch.zeros(n, A), embed, torch.zeros(n), sample=False)
    assert post2["deter"].shape == (n, PRESET.deter)
    assert not torch.allclose(post2["deter"], post["deter"])
    assert wm.feat_dim == wm.feat_size == PRESET.deter + PRESET.stoch * PRESET.classes


# ------------------------------------------------------------------ decoder_stride (a speed option)
@pytest.mark.parametrize("stride", [2, 4])
def test_decoder_stride_reconstructs_every_kth_step_only(deterministic_latents, stride):
    """With ``decoder_stride=k`` the decoder sees steps 0, k, 2k, ... of every sequence; the image
    and vector losses are their averages over those rows, and the other terms are unchanged."""
    shapes = observation_shapes_from_space(SPACES["MultiCamPolicy"])
    length = 9
    samples = make_samples(shapes, length=length)
    full = WorldModel(shapes, A, PRESET)
    strided = WorldModel(shapes, A, get_preset(PRESET, decoder_stride=stride))
    strided.load_state_dict(full.state_dict())
    seen = []
    decode = strided.decoder.decode_images
    strided.decoder.decode_images = lambda x: seen.append(x.shape[0]) or decode(x)
    _, post, metrics = strided.loss(samples)
    kept = list(range(0, length, stride))
    assert seen == [B * len(kept)]
    # the reference: the full model's reconstruction terms on the kept steps alone
    _, images, vectors = full.encoder(full.preprocess(samples.obs), return_inputs=True)
    images = images.unflatten(0, (B, length))[:, kept].flatten(0, 1)
    feat = full.get_feat(post)[:, kept]
    _, expected = reconstruction_loss(
        full.decoder.decode_images, full.decoder.decode_vectors, feat, images, vectors[:, kept], PRESET, None
    )
    for term in ("image_loss", "vector_loss"):
        assert metrics[f"world_model/{term}"] == pytest.approx(expected[term].item(), rel=1e-5)
    reference = full.loss(samples)[2]
    assert metrics["world_model/image_loss"] != pytest.approx(reference["world_model/image_loss"], rel=1e-5)
    for key in ("world_model/kl", "world_model/reward_loss", "world_model/cont_loss"):
        assert metrics[key] == pytest.approx(reference[key], rel=1e-6)


@pytest.mark.parametrize("stride", [0, -1])
def test_decoder_stride_must_be_positive(stride):
    with pytest.raises(ValueError, match="decoder_stride must be >= 1"):
        get_preset("tiny", decoder_stride=stride)
