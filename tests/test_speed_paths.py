"""The fast configuration computes what the float32 reference path computes (issue: speed).

Tolerances. The fused information gain is the same arithmetic in another order, so it is checked
in float64 to 1e-10. bfloat16 keeps 8 significant bits, so one rounding moves a value by at most
2**-9 (0.2 %); the conv stacks renormalise after every layer (LayerNorm), which keeps the error
from compounding, and the measured relative differences of the world-model loss terms on a fixed
batch were 2e-5 to 4e-3 (debug and tiny presets, untrained). The largest is the KL: a handful of
one-hot posterior samples flip (the same uniform draws meet logits that differ at the 1e-3 level).
The test allows 2 % (5x the largest measured) and a gradient cosine of 0.95 (measured 0.98-0.998).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch as th

import sb3_raif  # noqa: F401
from sb3_raif import RAIF
from sb3_raif.common import performance
from sb3_raif.common.presets import get_preset
from sb3_raif.raif.info_gain import IG_CHUNK, InfoGainEnsemble

ENV = "sb3_raif/PixelMountainCar-v0"


HAS_COMPILER = shutil.which("g++") is not None or shutil.which("c++") is not None


@pytest.mark.parametrize(
    ("layers", "frozen_weights", "compiled", "mean_act"),
    [
        (2, False, False, "tanh"),
        (2, False, False, "identity"),
        (0, False, False, "tanh"),
        (2, True, False, "tanh"),  # the behaviour case: only the input gradients are needed
        (2, True, False, "identity"),
        pytest.param(  # compiles its chunk kernels: with `make test-slow`
            2,
            True,
            True,
            "tanh",
            marks=[pytest.mark.slow, pytest.mark.skipif(not HAS_COMPILER, reason="no C++ compiler")],
        ),
    ],
)
def test_fused_info_gain_matches_reference(layers, frozen_weights, compiled, mean_act):
    th.manual_seed(0)
    preset = get_preset("debug", ig_layers=layers, stoch=8, classes=8)
    ens = InfoGainEnsemble(40, 2, 64, preset, mean_act=mean_act).double()
    with th.no_grad():
        ens.b_mean.mul_(4.0)  # means far enough out that the tanh bends
    ens.w_mean.requires_grad_(not frozen_weights)
    ens.b_mean.requires_grad_(not frozen_weights)
    ens.w_std.requires_grad_(not frozen_weights)
    ens.b_std.requires_grad_(not frozen_weights)
    rows = 3 * IG_CHUNK + 17  # several chunks and a ragged last one
    feat = th.randn(3, rows // 3 + 1, 40, dtype=th.float64)[:, : rows // 3].clone().requires_grad_(True)
    action = th.randn(3, rows // 3, 2, dtype=th.float64, requires_grad=True)
    noise = th.randn(ens.noise_shape(feat.shape[0] * feat.shape[1]), dtype=th.float64)
    weights = th.linspace(-1.0, 2.0, feat.shape[0] * feat.shape[1], dtype=th.float64).reshape(feat.shape[:2])
    results = []
    for fused in (False, True):
        ens.zero_grad()
        feat.grad = action.grad = None
        ig = ens.info_gain(feat, action, noise=noise, fused=fused, compiled=compiled and fused)
        (ig * weights).sum().backward()
        params = [p for p in ens.parameters() if p.requires_grad]
        grads = [feat.grad.clone(), action.grad.clone(), *(p.grad.clone() for p in params)]
        results.append([ig.detach().clone(), *grads])
    for ref, fast in zip(*results):
        assert th.allclose(ref, fast, rtol=0, atol=1e-10)


def test_eager_tanh_identity_matches_tanh():
    from sb3_raif.raif.info_gain import _tanh_identity_ as _tanh_

    x = th.cat([th.linspace(-20, 20, 100_001), th.tensor([0.0, -0.0, 1e-30, -1e-30, 1e4, -1e4, 3e38])])
    want = th.tanh(x)
    got = x.clone()
    assert _tanh_(got).data_ptr() == got.data_ptr()  # in place, as Tensor.tanh_
    assert th.allclose(got, want, rtol=0.0, atol=3e-7)
    assert got.abs().max() <= 1.0
    assert th.isnan(_tanh_(th.tensor([float("nan")]))).all()
    x64 = th.randn(1000, dtype=th.float64)
    assert th.allclose(_tanh_(x64.clone()), th.tanh(x64), rtol=0.0, atol=1e-15)


@pytest.mark.parametrize("members", [2, 3, 4, 7])
def test_unrolled_member_mean_matches_mean(members):
    from sb3_raif.raif.info_gain import _member_mean

    x = th.randn(members, 5, 33, dtype=th.float64)
    before = x.clone()
    got = _member_mean(x)
    assert got.shape == (5, 33)
    assert th.allclose(got, x.mean(0), rtol=0.0, atol=1e-15)
    assert th.equal(x, before)  # the members are left as they were
    assert th.allclose(_member_mean(x.float()), x.float().mean(0), rtol=0.0, atol=1e-6)


def test_info_gain_rejects_wrong_noise_shape():
    ens = InfoGainEnsemble(10, 1, 16, get_preset("debug"))
    with pytest.raises(ValueError, match="noise must have shape"):
        ens.info_gain(th.randn(5, 10), th.randn(5, 1), noise=th.randn(2, 5, 16))


def _pair(preset: str, **overrides):
    kwargs = dict(preset=preset, seed=0, learning_starts=256, buffer_size=2_000, **overrides)
    reference = RAIF("MultiCamPolicy", ENV, precision="float32", fused_kernels=False, **kwargs)
    reference.learn(256)  # random actions: fills the buffer, no update
    fast = RAIF("MultiCamPolicy", ENV, precision="bfloat16", fused_kernels=True, **kwargs)
    fast.policy.load_state_dict(reference.policy.state_dict())
    np.random.seed(0)  # noqa: NPY002 (the buffer samples with numpy's global RNG, as SB3's do)
    samples = reference.replay_buffer.sample(reference.batch_size, reference.sequence_length)
    return reference, fast, samples


def _world_model_loss(model: RAIF, samples, dtype):
    wm = model.policy.world_model
    wm.conv_dtype = dtype
    th.manual_seed(1)
    loss, _, metrics = wm.loss(samples)
    wm.zero_grad(set_to_none=True)
    loss.backward()
    grad = th.cat([p.grad.flatten() for p in wm.parameters() if p.grad is not None])
    return metrics, grad


@pytest.mark.parametrize("preset", ["debug", "tiny"])
def test_bf16_world_model_loss_matches_float32(preset):
    reference, fast, samples = _pair(preset, batch_size=4, sequence_length=16)
    ref_metrics, ref_grad = _world_model_loss(reference, samples, None)
    fast_metrics, fast_grad = _world_model_loss(fast, samples, th.bfloat16)
    for key in ("image_loss", "reward_loss", "cont_loss", "kl", "post_entropy", "prior_entropy", "loss"):
        ref, got = ref_metrics[f"world_model/{key}"], fast_metrics[f"world_model/{key}"]
        assert got == pytest.approx(ref, rel=0.02, abs=1e-4), key
    cosine = th.nn.functional.cosine_similarity(ref_grad, fast_grad, dim=0)
    assert cosine > 0.95
    # and the bf16 path really ran in bf16 (a float32 run gives bit-identical losses)
    assert fast_metrics["world_model/image_loss"] != ref_metrics["world_model/image_loss"]


def test_fused_behaviour_losses_match_reference(monkeypatch):
    # The multi-threaded noise draws other numbers than torch.randn: draw on the default generator
    # here so both paths see the same noise (the kernel itself is checked in float64 above).
    monkeypatch.setattr(performance, "MIN_PARALLEL_NORMALS", 2**62)
    reference, fast, samples = _pair("debug")
    starts, _ = reference.policy.train_world_model(samples)
    fast.policy.load_state_dict(reference.policy.state_dict())  # the same weights after that step
    out = []
    for model in (reference, fast):
        policy = model.policy
        flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in starts.items()}
        pref = {k[5:]: v for k, v in flat.items() if k.startswith("pref_")}
        th.manual_seed(2)
        actor_loss, critic_loss, metrics, _ = policy.behavior.losses(
            policy.world_model,
            {k: flat[k] for k in ("deter", "stoch", "logits")},
            objective_fn=policy.objective_fn(pref),
            start_cont=samples.cont.reshape(-1),
            frozen_modules=[policy.crspp, policy.info_gain],
        )
        out.append(
            (float(actor_loss.detach()), float(critic_loss.detach()), metrics["behavior/imag_objective"])
        )
    for ref, got in zip(*out):
        assert got == pytest.approx(ref, rel=1e-4, abs=1e-6)


def test_parallel_randn_is_standard_normal_and_reproducible(monkeypatch):
    monkeypatch.setattr(performance, "MIN_PARALLEL_NORMALS", 1)
    threads = th.get_num_threads()
    th.set_num_threads(2)
    try:
        th.manual_seed(5)
        first = performance.randn((3, 1001))
        th.manual_seed(5)
        second = performance.randn((3, 1001))
        assert th.equal(first, second)
        th.manual_seed(6)
        assert not th.equal(first, performance.randn((3, 1001)))
        big = performance.randn((1000, 1000))
        assert abs(float(big.mean())) < 0.005 and abs(float(big.std()) - 1.0) < 0.005
        halves = big.view(-1).chunk(2)  # the threads' parts are independent streams
        assert abs(float(th.corrcoef(th.stack(halves))[0, 1])) < 0.005
    finally:
        th.set_num_threads(threads)


def test_precision_names_are_checked():
    with pytest.raises(ValueError, match="precision must be one of auto, float32, bfloat16"):
        performance.resolve_precision("float16", th.device("cpu"))
    with pytest.raises(ValueError, match="precision must be one of"):
        RAIF("MultiCamPolicy", ENV, preset="debug", precision="fp16")
    assert performance.resolve_precision("float32", th.device("cpu")) is None
    assert performance.resolve_precision("bfloat16", th.device("cpu")) is th.bfloat16
    cpu = th.device("cpu")
    auto = performance.resolve_precision("auto", cpu, conv_depth=16)
    assert auto is (th.bfloat16 if performance.bf16_supported(cpu) else None)
    assert performance.resolve_precision("auto", cpu, conv_depth=4) is None  # small convs: float32 pays
    assert performance.resolve_precision("auto", cpu, conv_depth=None) is None  # no images


def test_tune_cpu_is_idempotent():
    first = performance.tune_cpu_allocator()
    assert performance.tune_cpu_allocator() is first
    assert performance.tune_cpu() is first


def test_denormals_flush_inside_the_update_only():
    denormal = th.tensor([1e-39])
    with performance.flush_denormals():
        assert float(denormal * 1.0) == 0.0  # a float32 denormal flushes to zero
    assert float(denormal * 1.0) > 0.0  # and the process default is back after the block
    with performance.flush_denormals(enabled=False):
        assert float(denormal * 1.0) > 0.0
    model = RAIF("MultiCamPolicy", ENV, preset="debug", seed=0, learning_starts=64, buffer_size=500)
    assert model.policy.flush_denormals  # tune_cpu=True on CPU
    model.learn(80)  # updates ran
    assert float(denormal * 1.0) > 0.0
    off = RAIF("MultiCamPolicy", ENV, preset="debug", seed=0, learning_starts=16, tune_cpu=False)
    assert not off.policy.flush_denormals


def test_capped_cpu_capability_gets_its_own_inductor_cache(monkeypatch):
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    monkeypatch.delenv("ATEN_CPU_CAPABILITY", raising=False)
    assert performance.isolate_inductor_cache() is None  # no cap: Inductor's default folder
    assert "TORCHINDUCTOR_CACHE_DIR" not in os.environ
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "AVX2")
    folder = performance.isolate_inductor_cache()
    assert folder == performance._default_inductor_cache_dir() + "_avx2"
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"] == folder
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", "/elsewhere")
    assert performance.isolate_inductor_cache() is None  # a folder the user gave is kept
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"] == "/elsewhere"


def test_compiling_policy_isolates_the_cache_under_a_cap(monkeypatch):
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    monkeypatch.setenv("ATEN_CPU_CAPABILITY", "avx2")
    kwargs = dict(preset="debug", seed=0, learning_starts=16, buffer_size=100)
    RAIF("MultiCamPolicy", ENV, **kwargs)
    assert "TORCHINDUCTOR_CACHE_DIR" not in os.environ  # nothing compiles: nothing changes
    RAIF("MultiCamPolicy", ENV, compile_networks=True, **kwargs)
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"].endswith("_avx2")


_CAPPED_THEN_NATIVE = textwrap.dedent(
    """
    import torch
    from sb3_raif.common import performance

    performance.isolate_inductor_cache()

    @torch.compile
    def centre(x):
        return ((x - x.mean(-1, keepdim=True)) / 16.0).transpose(1, 2).contiguous()

    x = torch.randn(64, 32, 32)
    want = ((x - x.mean(-1, keepdim=True)) / 16.0).transpose(1, 2)
    print(bool(torch.allclose(centre(x), want, atol=1e-5)))
    """
)


@pytest.mark.slow
@pytest.mark.skipif(not HAS_COMPILER, reason="torch.compile on CPU needs a C++ compiler")
@pytest.mark.skipif(
    th.backends.cpu.get_cpu_capability() not in ("AVX512", "AVX512_BF16", "AMX"),
    reason="the cap changes the vector width only on a CPU with AVX-512",
)
def test_capped_and_native_compiles_do_not_share_graphs(tmp_path):
    # The same graph compiled first under the AVX2 cap, then without it, in one temp folder:
    # without the separate cache the second run got the first's 8-wide code built 16-wide (wrong).
    env = {k: v for k, v in os.environ.items() if k not in ("TORCHINDUCTOR_CACHE_DIR", "ATEN_CPU_CAPABILITY")}
    env["TMPDIR"] = str(tmp_path)
    for extra in ({"ATEN_CPU_CAPABILITY": "avx2"}, {}):
        done = subprocess.run(
            [sys.executable, "-c", _CAPPED_THEN_NATIVE],
            env={**env, **extra},
            capture_output=True,
            text=True,
            timeout=600,
            check=False,
        )
        assert done.returncode == 0, done.stderr[-2000:]
        assert done.stdout.strip().splitlines()[-1] == "True", (extra, done.stdout)


def test_speed_settings_survive_save_and_load(tmp_path):
    model = RAIF(
        "MultiCamPolicy",
        ENV,
        preset="debug",
        seed=0,
        precision="float32",
        fused_kernels=False,
        learning_starts=16,
    )
    model.save(tmp_path / "agent")
    loaded = RAIF.load(tmp_path / "agent")
    assert loaded.policy.precision == "float32"
    assert loaded.policy.fused_kernels is False
    assert loaded.precision == "float32"


def test_acting_skips_mode_switch_when_unchanged(monkeypatch):
    model = RAIF("MultiCamPolicy", ENV, preset="debug", seed=0, learning_starts=16)
    obs, _ = model.env.reset(), None
    model.policy.set_training_mode(False)
    calls = []
    monkeypatch.setattr(th.nn.Module, "train", lambda self, mode=True: calls.append(mode) or self)
    model.predict(obs[0] if isinstance(obs, tuple) else obs)
    assert calls == []
    model.policy.set_training_mode(True)
    assert calls == [True]
