"""Networks: conv encoder/decoder shapes and pixel scaling, multi-camera stacking, MLP, GRU."""

import math

import pytest
import torch
from torch import nn

from sb3_raif.common.distributions import symlog
from sb3_raif.common.networks import (
    MLP,
    ConvDecoder,
    ConvEncoder,
    LayerNormGRUCell,
    MultiDecoder,
    MultiEncoder,
    conv_stages,
    frozen,
    images_to_float,
    init_trunc_normal_,
)
from sb3_raif.common.presets import get_preset

PRESET = get_preset("debug")


def _cams(n, size, channels=3):
    return {f"cam{i}": (channels, size, size) for i in range(n)}


def _images(shapes, lead=(2, 3)):
    return {k: torch.randint(0, 256, (*lead, *s), dtype=torch.uint8) for k, s in shapes.items()}


@pytest.mark.parametrize(("size", "stages"), [(32, 3), (64, 4), (128, 5), (48, 4)])
def test_conv_stages(size, stages):
    assert conv_stages(size, size, 4) == stages


def test_conv_stages_rejects_unhalvable():
    with pytest.raises(ValueError, match="cannot be halved"):
        conv_stages(3, 3, 4)
    with pytest.raises(ValueError, match="cannot be halved"):
        conv_stages(63, 63, 4)


@pytest.mark.parametrize("size", [32, 64, 128])
@pytest.mark.parametrize("cams", [1, 3])
def test_multi_encoder_decoder_shapes(size, cams):
    shapes = _cams(cams, size)
    enc = MultiEncoder(shapes, {}, PRESET)
    stages = int(math.log2(size // 4))
    # depth doubles per stage, ends at 4x4
    assert enc.out_dim == PRESET.cnn_depth * 2 ** (stages - 1) * 4 * 4
    obs = _images(shapes)
    embed = enc(obs)
    assert embed.shape == (2, 3, enc.out_dim)
    assert embed.dtype == torch.float32
    dec = MultiDecoder(PRESET.feat_size, shapes, {}, PRESET)
    out = dec(torch.randn(2, 3, PRESET.feat_size))
    assert set(out) == set(shapes)
    for key, value in out.items():
        assert value.shape == obs[key].shape  # decoder output shape equals input
        assert value.dtype == torch.float32


def test_single_step_and_unbatched_inputs():
    shapes = _cams(1, 64)
    enc = MultiEncoder(shapes, {}, PRESET)
    assert enc(_images(shapes, lead=(5,))).shape == (5, enc.out_dim)
    assert enc(_images(shapes, lead=())).shape == (enc.out_dim,)


def test_uint8_is_scaled_to_minus_one_one_once():
    x = torch.tensor([0, 255, 51], dtype=torch.uint8)
    torch.testing.assert_close(images_to_float(x), torch.tensor([-1.0, 1.0, 51 / 127.5 - 1.0]))
    # float input is taken as already converted (not scaled again)
    f = torch.rand(4)
    assert images_to_float(f) is f
    with pytest.raises(TypeError):
        images_to_float(torch.zeros(3, dtype=torch.int64))
    enc = ConvEncoder(3, 32, 32, PRESET.cnn_depth)
    img = torch.randint(0, 256, (4, 3, 32, 32), dtype=torch.uint8)
    torch.testing.assert_close(enc(img), enc(img.float() / 127.5 - 1.0))
    with pytest.raises(ValueError, match="expects"):
        enc(torch.zeros(4, 3, 64, 64, dtype=torch.uint8))


def test_cameras_are_stacked_along_channels():
    shapes = _cams(3, 32)
    enc = MultiEncoder(shapes, {}, PRESET)
    assert enc.cnn is not None and enc.cnn.input_shape == (9, 32, 32)
    obs = _images(shapes, lead=(4,))
    stacked = torch.cat([obs[k] for k in shapes], dim=1)
    torch.testing.assert_close(enc(obs), enc.cnn(stacked))
    dec = MultiDecoder(PRESET.feat_size, shapes, {}, PRESET)
    feat = torch.randn(4, PRESET.feat_size)
    full = dec.decode_images(feat)
    parts = dec(feat)
    assert full.shape == (4, 9, 32, 32)
    torch.testing.assert_close(parts["cam1"], full[:, 3:6])


def test_mismatched_camera_sizes_error():
    shapes = {"front": (3, 64, 64), "side": (3, 32, 32)}
    with pytest.raises(ValueError, match="same height and width"):
        MultiEncoder(shapes, {}, PRESET)
    with pytest.raises(ValueError, match="same height and width"):
        MultiDecoder(PRESET.feat_size, shapes, {}, PRESET)


def test_missing_key_error():
    enc = MultiEncoder(_cams(2, 32), {"v": 3}, PRESET)
    with pytest.raises(KeyError, match="missing"):
        enc({"cam0": torch.zeros(1, 3, 32, 32, dtype=torch.uint8), "v": torch.zeros(1, 3)})


def test_vector_encoder_symlogs_inputs_and_mixed_embed():
    shapes, vectors = _cams(1, 32), {"a": 3, "b": 2}
    enc = MultiEncoder(shapes, vectors, PRESET)
    obs = _images(shapes, lead=(2, 3))
    obs["a"] = torch.randn(2, 3, 3) * 1e6
    obs["b"] = torch.randn(2, 3, 2)
    embed = enc(obs)
    assert enc.cnn is not None and enc.mlp is not None
    assert embed.shape == (2, 3, enc.cnn.out_dim + enc.mlp.out_dim)
    assert torch.isfinite(embed).all()
    manual = enc.mlp.hidden(symlog(torch.cat([obs["a"], obs["b"]], -1)))
    torch.testing.assert_close(embed[..., enc.cnn.out_dim :], manual)
    dec = MultiDecoder(PRESET.feat_size, shapes, vectors, PRESET)
    out = dec(torch.randn(2, 3, PRESET.feat_size))
    assert out["a"].shape == (2, 3, 3) and out["b"].shape == (2, 3, 2)
    assert out["cam0"].shape == (2, 3, 3, 32, 32)


def test_conv_decoder_non_square():
    dec = ConvDecoder(10, 3, 32, 64, 4)
    assert dec(torch.randn(2, 10)).shape == (2, 3, 32, 64)
    enc = ConvEncoder(3, 32, 64, 4)
    assert enc(torch.zeros(2, 3, 32, 64, dtype=torch.uint8)).shape == (2, enc.out_dim)


def test_mlp_zero_init_and_identity():
    mlp = MLP(5, 2, 8, out_dim=7, zero_init_output=True)
    out = mlp(torch.randn(3, 5))
    assert out.shape == (3, 7) and torch.all(out == 0)
    ident = MLP(5, 0, 8)
    x = torch.randn(3, 5)
    assert ident.out_dim == 5
    torch.testing.assert_close(ident(x), x)
    blocks = [type(m) for m in MLP(4, 1, 6).hidden]
    assert blocks == [nn.Linear, nn.LayerNorm, nn.SiLU]


def test_layer_norm_gru_update_bias():
    cell = LayerNormGRUCell(3, 4)
    h = torch.randn(2, 4)
    assert cell(torch.randn(2, 3), h).shape == (2, 4)
    # With a zero linear layer every gate pre-activation is 0: reset=.5, cand=tanh(0)=0 and the
    # update gate is sigmoid(0 - 1), so h' = (1 - sigmoid(-1)) * h.
    nn.init.zeros_(cell.linear.weight)
    torch.testing.assert_close(cell(torch.randn(2, 3), h), (1 - torch.sigmoid(torch.tensor(-1.0))) * h)


def test_frozen_restores_flags():
    a, b = nn.Linear(2, 2), nn.Linear(2, 2)
    b.bias.requires_grad_(False)
    with frozen(a, b, None):
        assert not any(p.requires_grad for p in [*a.parameters(), *b.parameters()])
        y = a(torch.randn(3, 2, requires_grad=True)).sum()
    y.backward()
    assert a.weight.grad is None
    assert a.weight.requires_grad and b.weight.requires_grad and not b.bias.requires_grad


@pytest.mark.parametrize("frames", [1, 3, 4])
def test_encoder_matrix_path_for_acting_is_the_same_network(frames):
    """A few frames without gradients run as matrix products: the same function as the convs."""
    from sb3_raif.common.networks import GEMM_MAX_BATCH

    torch.manual_seed(0)
    enc = ConvEncoder(6, 32, 32, depth=4)
    images = torch.randint(0, 256, (frames, 6, 32, 32), dtype=torch.uint8)
    assert frames <= GEMM_MAX_BATCH
    with torch.no_grad():
        fast = enc(images)
    reference = enc(images)  # gradients on: the conv path
    torch.testing.assert_close(fast, reference.detach(), rtol=1e-5, atol=1e-5)
    # an optimiser step changes the weights in place: the cached kernel matrices follow
    reference.square().mean().backward()
    torch.optim.SGD(enc.parameters(), lr=0.5).step()
    with torch.inference_mode():
        after = enc(images)
    torch.testing.assert_close(after, enc(images).detach(), rtol=1e-5, atol=1e-5)
    assert not torch.allclose(after, fast), "the weights moved, so must the output"


def test_encoder_matrix_path_reads_each_convs_geometry_and_activation():
    """The matrix path takes kernel size, stride, padding and activation from the modules, so a
    stage built otherwise (3x3 kernels, ReLU) still gives the conv path's output."""
    torch.manual_seed(0)
    enc = ConvEncoder(3, 32, 48, depth=4)
    enc.layers[0] = nn.Conv2d(3, 4, 3, stride=2, padding=1, bias=False).to(memory_format=torch.channels_last)
    enc.layers[2] = nn.ReLU()
    images = torch.randint(0, 256, (2, 3, 32, 48), dtype=torch.uint8)
    with torch.no_grad():
        fast = enc(images)
    torch.testing.assert_close(fast, enc(images).detach(), rtol=1e-5, atol=1e-5)


def test_trunc_normal_init_is_the_authors_initialiser():
    """Every dense and conv layer: a normal cut at two standard deviations with variance
    1 / fan_avg (DreamerV3's ``winit: normal, fan: avg``), zero biases; zeroed outputs stay zero."""
    torch.manual_seed(0)
    dense, conv, head = (
        nn.Linear(300, 500),
        nn.Conv2d(16, 32, 4),
        MLP(8, 1, 16, out_dim=3, zero_init_output=True),
    )
    init_trunc_normal_(nn.Sequential(dense, conv, head))
    for weight, fan_in, fan_out in (
        (dense.weight.detach(), 300, 500),
        (conv.weight.detach(), 16 * 16, 32 * 16),
    ):
        std = math.sqrt(2.0 / (fan_in + fan_out))
        assert abs(float(weight.std()) / std - 1.0) < 0.03
        assert float(weight.abs().max()) <= 2.0 * std / 0.87962566 + 1e-6
        assert abs(float(weight.mean())) < 0.05 * std
    assert not dense.bias.any() and not conv.bias.any()
    assert not head.out.weight.any() and not head.out.bias.any()
    assert head.hidden[0].weight.std() > 0
