"""What a result records about the machine and the compute path that made it."""

import types

import torch

import sb3_raif  # noqa: F401
from sb3_raif import RAIF
from sb3_raif.common import performance
from sb3_raif.common.mkl_vendor import mkl_fast_kernels
from sb3_raif.common.provenance import compute_path, cpu_label, cpu_model, machine

ENV_ID = "sb3_raif/PixelMountainCar-v0"


def test_machine_names_the_cpu_and_its_bf16():
    info = machine()
    assert info["cpu_model"] == cpu_model() and cpu_model()
    assert info["cpu_bf16"] is performance._cpu_has_bf16()
    assert info["cpus"] >= 1
    assert info["cpu_isa"] == torch.backends.cpu.get_cpu_capability()
    assert info["mkl_fast_kernels"] is mkl_fast_kernels()
    family, _, model = str(info["cpu_family_model"]).partition("/")  # on Linux
    assert family.isdigit() and model.isdigit()


def test_cpu_label_names_what_a_run_recorded():
    zen3 = dict(cpu_model="AMD EPYC", cpu_family_model="25/1", cpu_isa="AVX2", cpu_bf16=False)
    assert cpu_label(zen3) == "AMD EPYC (family 25 model 1, AVX2)"
    zen4 = dict(cpu_model="AMD EPYC", cpu_family_model="25/17", cpu_isa="AVX512", cpu_bf16=True)
    assert cpu_label(zen4) == "AMD EPYC (family 25 model 17, AVX512, native bf16)"
    # a run recorded before the family and the ISA were: its model name and its bf16 flag
    assert cpu_label(dict(cpu_model="AMD EPYC", cpu_bf16=True)) == "AMD EPYC (native bf16)"
    assert cpu_label(dict(cpu_model="AMD EPYC", cpu_bf16=False)) == "AMD EPYC (no native bf16)"
    assert cpu_label(dict(cpu_model="AMD EPYC")) == "AMD EPYC"
    assert cpu_label({}) == "unknown CPU"


def test_compute_path_follows_precision_and_the_conv_depth():
    kwargs = dict(preset="tiny", learning_starts=64, buffer_size=1000)
    assert compute_path(RAIF("MultiCamPolicy", ENV_ID, precision="float32", **kwargs)) == "float32"
    assert compute_path(RAIF("MultiCamPolicy", ENV_ID, precision="bfloat16", **kwargs)) == "bf16"
    auto = "bf16" if performance._cpu_has_bf16() else "float32"
    assert compute_path(RAIF("MultiCamPolicy", ENV_ID, **kwargs)) == auto
    # the debug preset's 4-channel convs are below MIN_BF16_CONV_DEPTH: float32 on any CPU
    debug = RAIF("MultiCamPolicy", ENV_ID, preset="debug", learning_starts=64, buffer_size=1000)
    assert compute_path(debug) == "float32"
    assert compute_path(types.SimpleNamespace(policy=object())) == "float32", "SB3's own algorithms"
