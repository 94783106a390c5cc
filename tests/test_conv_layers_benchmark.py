"""benchmarks/conv_layers.py: a row per convolution with the FLOPs torch counts (times unchecked)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

SCRIPT = "benchmarks/conv_layers.py"


def test_one_row_per_convolution_with_the_flops_torch_counts(load_script):
    bench = load_script(SCRIPT)
    rows = bench.layer_rows("debug", frames=2, min_time=0.01)
    # debug: 64x64 halved to 4x4 in 4 stages, depth 4: encoder 3->4->8->16->32, decoder back to 3
    assert [r["layer"] for r in rows] == [
        "encoder 3 -> 4, 64x64 -> 32x32",
        "encoder 4 -> 8, 32x32 -> 16x16",
        "encoder 8 -> 16, 16x16 -> 8x8",
        "encoder 16 -> 32, 8x8 -> 4x4",
        "decoder 32 -> 16, 4x4 -> 8x8",
        "decoder 16 -> 8, 8x8 -> 16x16",
        "decoder 8 -> 4, 16x16 -> 32x32",
        "decoder 4 -> 3, 32x32 -> 64x64",
    ]
    with FlopCounterMode(display=False) as counter:
        F.conv2d(torch.randn(2, 3, 64, 64), torch.randn(4, 3, 4, 4), stride=2, padding=1)
    assert rows[0]["gflop"] == counter.get_total_flops() / 1e9
    with FlopCounterMode(display=False) as counter:
        F.conv_transpose2d(torch.randn(2, 4, 32, 32), torch.randn(4, 3, 4, 4), stride=2, padding=1)
    assert rows[-1]["gflop"] == counter.get_total_flops() / 1e9
    assert all(r[key] > 0 for r in rows for key in ("forward_ms", "backward_ms", "gemm_ms"))


def test_main_prints_the_gemm_peak_and_a_line_per_layer(capsys, load_script):
    load_script(SCRIPT).main(["--preset", "debug", "--frames", "2", "--min-time", "0.01"])
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].startswith("GEMM 2048^2 float32:") and "GFLOP/s on 1 thread(s)" in lines[1]
    assert len([line for line in lines if line.startswith(("encoder", "decoder"))]) == 8
