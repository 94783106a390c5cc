"""benchmarks/profile_update.py: profiler events sorted into parts, one table per update profiled."""

from __future__ import annotations

import json
import re

import pytest

SCRIPT = "benchmarks/profile_update.py"


@pytest.mark.parametrize(
    ("name", "part"),
    [
        ("aten::convolution_backward", "convolutions"),
        ("aten::mkldnn_convolution", "convolutions"),
        ("aten::mm", "matrix products"),
        ("aten::baddbmm", "matrix products"),
        ("aten::normal_", "random draws"),
        ("## Call CompiledFxGraph fdofb3ft4i7frsv32czotplto2vc ##", "compiled kernels"),
        ("aten::native_layer_norm", "other ATen ops"),
        ("aten::copy_", "other ATen ops"),
        ("autograd::engine::evaluate_function: MmBackward0", "framework"),
        ("TorchDynamo Cache Lookup", "framework"),
        ("_ChunkedInfoGainBackward", "framework"),
    ],
)
def test_each_profiler_event_counts_to_one_part(name, part, load_script):
    assert load_script(SCRIPT).part_of(name) == part


def test_flops_split_into_convolutions_and_products(load_script):
    bench = load_script(SCRIPT)
    assert bench.flop_part("aten.convolution_backward.default") == "convolutions"
    assert bench.flop_part("aten.convolution.default") == "convolutions"
    assert bench.flop_part("aten.bmm.default") == "matrix products"


def test_a_profile_accounts_for_the_profiled_time_and_counts_flops(capsys, tmp_path, load_script):
    bench = load_script(SCRIPT)
    out_json = tmp_path / "profile.json"
    bench.main(
        ["--preset", "debug", "--batch-size", "2", "--warmup", "0", "--repeats", "1", "--updates", "1",
         "--fill", "64", "--gemm-time", "0.05", "--top", "4", "--json", str(out_json)]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert "2 x 8" in out
    for part in bench.PARTS:
        assert re.search(rf"\| {part} \| [\d,]+ \| \d+ % \|", out), part
    result = json.loads(out_json.read_text())
    # every op's self time plus the Python between them is the profiled wall time
    assert sum(result["parts"].values()) == pytest.approx(result["profiled_ms"], rel=0.02)
    assert result["gflop"]["convolutions"] > 0 and result["gflop"]["matrix products"] > 0
    assert result["parts"]["convolutions"] > 0 and result["parts"]["compiled kernels"] == 0
    assert len(re.findall(r"^\| `", out, flags=re.M)) == 4  # --top ops listed


def test_bad_counts_are_a_usage_error(capsys, load_script):
    with pytest.raises(SystemExit):
        load_script(SCRIPT).main(["--repeats", "0"])
    assert "--repeats >= 1" in capsys.readouterr().err
