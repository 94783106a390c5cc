"""CRSPP (eq. 5): shapes, resets, the masked balanced KL, stop-gradient, and contrastive learning."""

import math

import pytest
import torch

from sb3_raif.common.presets import get_preset
from sb3_raif.raif.preference import CRSPP, balanced_kl_per_step, expected_cosine_to_sample
from sb3_raif.raif.world_model import WorldModel, detach_states

PRESET = get_preset("debug")
B, T, A = 4, 8, 2
IMAGE_SHAPE = (3, 16, 16)


@pytest.fixture(scope="module")
def world_model():
    torch.manual_seed(0)
    return WorldModel({"image": IMAGE_SHAPE}, A, PRESET)


def make_batch(world_model, seed=0, batch=B, length=T):
    """World-model embeddings and posterior of random images; is_first with an inner boundary."""
    gen = torch.Generator().manual_seed(seed)
    images = torch.randint(0, 256, (batch, length, *IMAGE_SHAPE), dtype=torch.uint8, generator=gen)
    action = torch.rand(batch, length, A, generator=gen) * 2 - 1
    is_first = torch.zeros(batch, length)
    is_first[:, 0] = 1.0
    is_first[1, length // 2] = 1.0
    with torch.no_grad():
        embed = world_model.encode_obs(images)
        wm_post, _ = world_model.rssm.observe(embed, action, is_first)
    return embed, is_first, detach_states(wm_post)


def make_crspp(world_model, seed=1, **overrides):
    torch.manual_seed(seed)
    preset = PRESET.replace(**overrides) if overrides else PRESET
    return CRSPP(world_model.encoder.out_dim, preset)


def test_shapes_and_feat_dim_match_world_model(world_model):
    crspp = make_crspp(world_model)
    embed, is_first, wm_post = make_batch(world_model)
    post, prior = crspp.observe(embed, is_first)
    for states in (post, prior):
        for key in ("deter", "stoch", "logits"):
            assert states[key].shape == wm_post[key].shape, key
    assert crspp.get_feat(post).shape == (B, T, world_model.feat_dim)
    assert crspp.feat_size == world_model.feat_dim
    # one-hot samples
    assert torch.allclose(post["stoch"].sum(-1), torch.ones(B, T, PRESET.stoch))
    # preference rollout: start included, then H action-free prior steps
    start = {k: v.reshape(-1, *v.shape[2:]) for k, v in post.items()}
    horizon = 3
    traj = crspp.imagine(start, horizon)
    assert traj["deter"].shape == (horizon + 1, B * T, PRESET.deter)
    assert traj["stoch"].shape == (horizon + 1, B * T, PRESET.stoch, PRESET.classes)
    assert traj["logits"].shape == traj["stoch"].shape
    for key in traj:
        assert torch.equal(traj[key][0], start[key])
    assert not torch.equal(traj["deter"][1], traj["deter"][0])
    assert crspp.get_feat(traj).shape == (horizon + 1, B * T, world_model.feat_dim)
    # preferred_feat: deterministic posterior-mode features
    pref = crspp.preferred_feat(embed, is_first)
    assert pref.shape == (B, T, world_model.feat_dim)
    assert torch.equal(pref, crspp.preferred_feat(embed, is_first))
    with torch.no_grad():
        images = world_model.decoder(pref)["image"]
    assert images.shape == (B, T, *IMAGE_SHAPE)


@pytest.mark.parametrize("initial", ["learned", "zeros"])
def test_observe_matches_obs_step_and_resets_at_is_first(world_model, initial):
    crspp = make_crspp(world_model, rssm_initial=initial)
    with torch.no_grad():  # a non-zero learned initial state
        if initial == "learned":
            crspp.initial_deter.normal_()
    embed, is_first, _ = make_batch(world_model)
    post, prior = crspp.observe(embed, is_first, sample=False)
    state = None
    for t in range(T):
        p_t, q_t = crspp.obs_step(state, embed[:, t], is_first[:, t], sample=False)
        for key in ("deter", "stoch", "logits"):
            assert torch.allclose(p_t[key], post[key][:, t], atol=1e-5), (key, t)
            assert torch.allclose(q_t[key], prior[key][:, t], atol=1e-5), (key, t)
        state = p_t
    # Row 1 resets at T // 2: what came before must not matter from there on ...
    cut = T // 2
    changed = embed.clone()
    changed[1, :cut] = torch.randn_like(changed[1, :cut]) * 5
    post2, _ = crspp.observe(changed, is_first, sample=False)
    assert torch.allclose(post2["deter"][1, cut:], post["deter"][1, cut:], atol=1e-6)
    assert torch.equal(post2["stoch"][1, cut:], post["stoch"][1, cut:])
    # ... but it does before the reset, and without the reset flag (the test can fail).
    assert not torch.allclose(post2["deter"][1, :cut], post["deter"][1, :cut])
    no_reset = is_first.clone()
    no_reset[1, cut] = 0.0
    post3, _ = crspp.observe(changed, no_reset, sample=False)
    assert not torch.allclose(post3["deter"][1, cut:], post["deter"][1, cut:], atol=1e-4)
    # the reset state is the initial state: first row of row 1's second episode == t = 0 of a
    # fresh sequence with the same embedding
    fresh, _ = crspp.obs_step(None, embed[1:2, cut], None, sample=False)
    assert torch.allclose(fresh["deter"], post["deter"][1:2, cut], atol=1e-6)


def test_balanced_kl_matches_world_model_kl_loss(world_model):
    torch.manual_seed(3)
    post = {"logits": torch.randn(B, T, PRESET.stoch, PRESET.classes) * 3}
    prior = {"logits": torch.randn(B, T, PRESET.stoch, PRESET.classes) * 3}
    ref, _ = world_model.rssm.kl_loss(post, prior)
    per_step, raw = balanced_kl_per_step(
        post["logits"], prior["logits"], PRESET.unimix, PRESET.free_bits, PRESET.kl_dyn, PRESET.kl_rep
    )
    assert per_step.shape == (B, T)
    assert torch.allclose(per_step.mean(), ref, atol=1e-6)
    assert (raw >= 0).all()


def _recompute(crspp, embed, is_first, wm_post, rho, seed):
    """Loss terms recomputed independently of ``CRSPP.loss`` with the same random samples."""
    torch.manual_seed(seed)
    with torch.no_grad():
        post, prior = crspp.observe(embed, is_first)
    per_step, _ = balanced_kl_per_step(
        post["logits"], prior["logits"], PRESET.unimix, PRESET.free_bits, PRESET.kl_dyn, PRESET.kl_rep
    )
    wm_feat = world_model_feat(wm_post)
    cos = torch.nn.functional.cosine_similarity(crspp.get_feat(post), wm_feat, dim=-1)
    contrast = -PRESET.contrast_scale * (rho * cos).mean()
    # eq. 5: the KL kept on rho > 0 steps, averaged over all B x T steps
    kl = (per_step * (rho > 0)).mean()
    return kl, contrast


def world_model_feat(wm_post):
    return torch.cat([wm_post["deter"], wm_post["stoch"].flatten(-2)], dim=-1)


def test_kl_only_on_positive_steps_averaged_over_the_batch(world_model):
    crspp = make_crspp(world_model)
    embed, is_first, wm_post = make_batch(world_model)
    gen = torch.Generator().manual_seed(5)
    # no positive step: the loss is the pure contrast term
    rho = -torch.rand(B, T, generator=gen)
    rho[0, :3] = 0.0
    torch.manual_seed(11)
    loss, _, metrics = crspp.loss(embed, is_first, wm_post, rho)
    kl, contrast = _recompute(crspp, embed, is_first, wm_post, rho, 11)
    assert torch.allclose(loss, contrast, atol=1e-6)
    assert metrics["crspp/kl"] == 0.0
    assert math.isnan(metrics["crspp/similarity_pos"])
    assert not math.isnan(metrics["crspp/similarity_neg"])
    assert metrics["crspp/positive_fraction"] == 0.0
    # positive steps: KL = their balanced KL (>= free-bits floor) summed, over B x T
    rho[2, 1] = 0.7
    rho[3, 5] = 0.2
    rho[3, 6] = 1.0
    torch.manual_seed(12)
    loss, _, metrics = crspp.loss(embed, is_first, wm_post, rho)
    kl, contrast = _recompute(crspp, embed, is_first, wm_post, rho, 12)
    assert torch.allclose(loss, kl + contrast, atol=1e-6)
    floor = PRESET.free_bits * (PRESET.kl_dyn + PRESET.kl_rep)
    assert float((loss - contrast).detach()) >= 3 * floor / (B * T) - 1e-6
    assert metrics["crspp/kl"] == pytest.approx(float(kl), abs=1e-6)
    assert metrics["crspp/contrast"] == pytest.approx(float(contrast), abs=1e-6)
    assert metrics["crspp/loss"] == pytest.approx(float(loss.detach()), abs=1e-6)
    assert metrics["crspp/positive_fraction"] == pytest.approx(3 / (B * T))
    assert -1.0 <= metrics["crspp/similarity_pos"] <= 1.0
    # no rho < 0 step: similarity_neg is nan
    _, _, metrics = crspp.loss(embed, is_first, wm_post, rho.clamp(min=0.0))
    assert math.isnan(metrics["crspp/similarity_neg"])


def test_stoch_agreement_counts_categoricals_with_the_world_models_class(world_model):
    crspp = make_crspp(world_model)
    embed, is_first, wm_post = make_batch(world_model)
    rho = torch.ones(B, T)
    torch.manual_seed(21)  # (the logits of a step depend on the previous step's draw)
    with torch.no_grad():
        post, _ = crspp.observe(embed, is_first)
    expected = (post["logits"].argmax(-1) == wm_post["logits"].argmax(-1)).float().mean()
    torch.manual_seed(21)
    _, _, metrics = crspp.loss(embed, is_first, wm_post, rho)
    assert metrics["crspp/stoch_agreement"] == pytest.approx(float(expected))
    # the modes (logits) count, not the draws: against its own posterior every categorical
    # agrees; with the classes of one step moved, that step's share is lost
    own = detach_states(post)
    torch.manual_seed(21)
    _, _, metrics = crspp.loss(embed, is_first, own, rho)
    assert metrics["crspp/stoch_agreement"] == pytest.approx(1.0)
    moved = {**own, "logits": own["logits"].clone()}
    moved["logits"][0, 0] = own["logits"][0, 0].roll(1, dims=-1)
    torch.manual_seed(21)
    _, _, metrics = crspp.loss(embed, is_first, moved, rho)
    assert metrics["crspp/stoch_agreement"] == pytest.approx(1.0 - 1.0 / (B * T))


def test_expected_cosine_is_the_mean_over_sampled_targets():
    gen = torch.Generator().manual_seed(3)
    D, S, C = 6, 3, 4
    x = torch.randn(5, D + S * C, generator=gen, requires_grad=True)
    deter = torch.randn(5, D, generator=gen)
    probs = torch.softmax(torch.randn(5, S, C, generator=gen), -1)
    exact = expected_cosine_to_sample(x, deter, probs)
    draws = 20_000
    index = torch.multinomial(probs.reshape(-1, C), draws, replacement=True, generator=gen)  # (5 S, N)
    onehot = torch.nn.functional.one_hot(index.T.reshape(draws, 5, S), C).float()
    targets = torch.cat([deter.expand(draws, 5, D), onehot.flatten(-2)], -1)
    sampled = torch.nn.functional.cosine_similarity(x.expand(draws, -1, -1), targets, dim=-1)
    assert torch.allclose(exact, sampled.mean(0), atol=0.01)
    # the gradient is that of the mean too, and none reaches the target
    (grad_exact,) = torch.autograd.grad(exact.sum(), x)
    (grad_sampled,) = torch.autograd.grad(sampled.mean(0).sum(), x)
    assert torch.allclose(grad_exact, grad_sampled, atol=0.01)
    # a one-hot "distribution" gives the plain cosine
    hard = torch.nn.functional.one_hot(probs.argmax(-1), C).float()
    plain = torch.nn.functional.cosine_similarity(x, torch.cat([deter, hard.flatten(-2)], -1), dim=-1)
    assert torch.allclose(expected_cosine_to_sample(x, deter, hard), plain, atol=1e-6)


def test_expected_target_option_uses_the_posterior_probabilities(world_model):
    from sb3_raif.common.distributions import unimix_probs

    crspp = make_crspp(world_model, crspp_target="expected")
    embed, is_first, wm_post = make_batch(world_model)
    rho = torch.linspace(-1.0, 1.0, B * T).reshape(B, T)
    torch.manual_seed(31)
    loss, post, metrics = crspp.loss(embed, is_first, wm_post, rho)
    probs = unimix_probs(wm_post["logits"], PRESET.unimix)
    cos = expected_cosine_to_sample(crspp.get_feat(post), wm_post["deter"], probs)
    assert metrics["crspp/contrast"] == pytest.approx(
        float(-PRESET.contrast_scale * (rho * cos.detach()).mean()), abs=1e-6
    )
    # the draw of the world model's sample no longer matters
    other = {**wm_post, "stoch": wm_post["stoch"].roll(1, dims=-1)}
    torch.manual_seed(31)
    _, _, again = crspp.loss(embed, is_first, other, rho)
    assert again["crspp/contrast"] == pytest.approx(metrics["crspp/contrast"], abs=1e-7)
    torch.manual_seed(31)
    _, _, paper = make_crspp(world_model).loss(embed, is_first, other, rho)
    assert paper["crspp/contrast"] != pytest.approx(metrics["crspp/contrast"], abs=1e-4)
    # "mode": the plain cosine to the posterior's most likely classes, whatever was drawn
    torch.manual_seed(31)
    _, post, by_mode = make_crspp(world_model, crspp_target="mode").loss(embed, is_first, other, rho)
    hard = torch.nn.functional.one_hot(wm_post["logits"].argmax(-1), PRESET.classes).float()
    target = torch.cat([wm_post["deter"], hard.flatten(-2)], -1)
    cos = torch.nn.functional.cosine_similarity(crspp.get_feat(post).detach(), target, dim=-1)
    assert by_mode["crspp/contrast"] == pytest.approx(
        float(-PRESET.contrast_scale * (rho * cos).mean()), abs=1e-6
    )
    with pytest.raises(ValueError, match="crspp_target"):
        PRESET.replace(crspp_target="probs")


def test_no_gradient_into_world_model_posterior(world_model):
    # free_bits=0 so that the (small, untrained) KL also sends gradients into the prior head
    crspp = make_crspp(world_model, free_bits=0.0)
    embed, is_first, wm_post = make_batch(world_model)
    wm_post = {k: v.clone().requires_grad_(True) for k, v in wm_post.items()}
    embed = embed.clone().requires_grad_(True)
    rho = torch.linspace(-1.0, 1.0, B * T).reshape(B, T)
    loss, post, _ = crspp.loss(embed, is_first, wm_post, rho)
    loss.backward()
    for key, value in wm_post.items():
        assert value.grad is None or not value.grad.any(), key
    # CRSPP parameters and the shared embedding (encoder) do get gradients
    for name, param in crspp.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, name
    assert embed.grad is not None and embed.grad.abs().sum() > 0
    # the returned posterior is the CRSPP's, attached
    assert post["deter"].requires_grad


def _mean_similarities(crspp, embed, is_first, wm_post, rho, repeats=4):
    pos, neg = [], []
    with torch.no_grad():
        for _ in range(repeats):
            _, _, metrics = crspp.loss(embed, is_first, wm_post, rho)
            pos.append(metrics["crspp/similarity_pos"])
            neg.append(metrics["crspp/similarity_neg"])
    return sum(pos) / repeats, sum(neg) / repeats


def test_contrast_pulls_positive_and_pushes_negative_steps(world_model):
    crspp = make_crspp(world_model, seed=2)
    embed, is_first, wm_post = make_batch(world_model, seed=4)
    rho = torch.zeros(B, T)
    rho[0] = 1.0
    rho[1, : T // 2] = 0.5  # first episode of row 1 positive ...
    rho[1, T // 2 :] = -0.5  # ... its second negative
    rho[2] = -1.0
    rho[3, ::2] = 1.0
    rho[3, 1::2] = -1.0
    torch.manual_seed(0)
    pos0, neg0 = _mean_similarities(crspp, embed, is_first, wm_post, rho)
    optim = torch.optim.Adam(crspp.parameters(), lr=3e-3)
    for _ in range(60):
        loss, _, _ = crspp.loss(embed, is_first, wm_post, rho)
        optim.zero_grad()
        loss.backward()
        optim.step()
    pos1, neg1 = _mean_similarities(crspp, embed, is_first, wm_post, rho)
    assert pos1 > pos0 + 0.1, (pos0, pos1)
    assert neg1 < neg0 - 0.1, (neg0, neg1)
    assert pos1 > neg1 + 0.3, (pos1, neg1)


def test_input_checks(world_model):
    crspp = make_crspp(world_model)
    embed, is_first, wm_post = make_batch(world_model)
    with pytest.raises(ValueError, match="must share"):
        crspp.observe(embed, is_first[:, :-1])
    with pytest.raises(ValueError, match="rho"):
        crspp.loss(embed, is_first, wm_post, torch.zeros(B))
    with pytest.raises(ValueError, match="flattened"):
        crspp.imagine(wm_post, 2)
