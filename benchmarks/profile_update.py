"""Where one RAIF update spends its time: torch.profiler's self times grouped by kind of work.

Usage::

    python benchmarks/profile_update.py                      # tiny, 16 x 64, the fast path (defaults)
    python benchmarks/profile_update.py --compile            # with compile_networks=True
    python benchmarks/profile_update.py --batch-size 8       # the demo's 8 x 64
    python benchmarks/profile_update.py --precision float32  # the float32 path on a bf16 CPU

The model is built as ``benchmarks/alternating.py`` builds it (pixel mountain car, random actions
in the buffer first, RAIF's defaults plus the given settings). After ``--warmup`` updates it times
``--repeats`` updates without the profiler (the median is the update's cost), profiles
``--updates`` more with ``torch.profiler`` and counts one update's matrix and convolution FLOPs
with ``torch.utils.flop_counter``. Every profiled op's self time on the training thread (the
update's wall time: the intra-op threads work inside it) goes to one part:

* convolutions: oneDNN's convolutions, forward and backward;
* matrix products: ``mm``, ``addmm``, ``bmm``, ``baddbmm`` and the like, also those that Inductor
  calls from a compiled graph;
* random draws: the normal and uniform generators (the information gain's noise);
* compiled kernels: Inductor's fused loops (``compile_networks``), their GEMMs excluded;
* other ATen ops: elementwise work, reductions, copies, the heads' small ops;
* framework: autograd nodes, Dynamo's guards, the Python bodies of custom autograd functions;
* Python between ops: the profiled wall time that no op accounts for.

For the two FLOP-heavy parts the table gives their GFLOP per update, the rate they ran at, and the
milliseconds they would take at the rate of a large float32 GEMM on the same threads (the first
line): a part that already runs at that rate gets faster only with less arithmetic.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
# the sibling scripts: the model as alternating.py builds it, the GEMM rate as conv_layers.py measures it
from alternating import build, one_update, write_json
from conv_layers import gemm_gflops

CONVOLUTIONS = "convolutions"
MATRIX_PRODUCTS = "matrix products"
RANDOM = "random draws"
COMPILED = "compiled kernels"
ATEN = "other ATen ops"
FRAMEWORK = "framework"
PYTHON = "Python between ops"
PARTS = (CONVOLUTIONS, MATRIX_PRODUCTS, RANDOM, COMPILED, ATEN, FRAMEWORK, PYTHON)

_CONV_OPS = {
    "aten::convolution",
    "aten::_convolution",
    "aten::convolution_backward",
    "aten::mkldnn_convolution",
    "aten::conv2d",
    "aten::conv_transpose2d",
    "aten::cudnn_convolution",
    "aten::cudnn_convolution_transpose",
}
_GEMM_OPS = {
    "aten::mm",
    "aten::addmm",
    "aten::bmm",
    "aten::baddbmm",
    "aten::addbmm",
    "aten::matmul",
    "aten::linear",
    "aten::_addmm_activation",
}
_RANDOM_OPS = {"aten::normal_", "aten::uniform_", "aten::randn", "aten::rand", "aten::bernoulli_"}


def part_of(name: str) -> str:
    """The part a profiler event's self time counts to, from its name."""
    if name in _CONV_OPS:
        return CONVOLUTIONS
    if name in _GEMM_OPS:
        return MATRIX_PRODUCTS
    if name in _RANDOM_OPS:
        return RANDOM
    if name.startswith("## Call CompiledFxGraph"):
        return COMPILED
    if name.startswith("aten::"):
        return ATEN
    return FRAMEWORK


def flop_part(op_name: str) -> str:
    """The part a FLOP-counted op belongs to (the counter knows only convolutions and products)."""
    return CONVOLUTIONS if "convolution" in op_name else MATRIX_PRODUCTS


def profile_update(model, updates: int) -> tuple[dict[str, float], list[tuple[str, float, int]], float]:
    """Self milliseconds per update of each part, the ops (name, ms per update, calls per update)
    by self time, and the profiled wall milliseconds per update."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        start = time.perf_counter()
        for _ in range(updates):
            one_update(model)
        wall_ms = 1000.0 * (time.perf_counter() - start) / updates
    parts = dict.fromkeys(PARTS, 0.0)
    ops = []
    for event in prof.key_averages():
        ms = event.self_cpu_time_total / 1000.0 / updates
        parts[part_of(event.key)] += ms
        ops.append((event.key, ms, event.count // updates))
    parts[PYTHON] = max(wall_ms - sum(parts.values()), 0.0)
    ops.sort(key=lambda op: -op[1])
    return parts, ops, wall_ms


def count_flops(model) -> dict[str, float]:
    """GFLOP of one update per part (convolutions, matrix products)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        one_update(model)
    gflop = {CONVOLUTIONS: 0.0, MATRIX_PRODUCTS: 0.0}
    for op, flops in counter.get_flop_counts().get("Global", {}).items():
        gflop[flop_part(str(op))] += flops / 1e9
    return gflop


def report(result: dict[str, Any]) -> str:
    """The Markdown table of one profile (``result`` as :func:`measure` returns it)."""
    rate = result["gemm_gflops"]
    lines = [
        f"update {result['update_ms']:,.0f} ms (median of {result['repeats']}), profiled "
        f"{result['profiled_ms']:,.0f} ms; {sum(result['gflop'].values()):.1f} GFLOP of convolutions "
        f"and matrix products; float32 GEMM 2048^2: {rate:.0f} GFLOP/s",
        "",
        "| part | ms per update | share | GFLOP | GFLOP/s | ms at the GEMM rate |",
        "|---|---|---|---|---|---|",
    ]
    total = sum(result["parts"].values())
    for part in PARTS:
        ms = result["parts"][part]
        gflop = result["gflop"].get(part)
        flops = ["", "", ""]
        if gflop and ms > 0:
            flops = [f"{gflop:.1f}", f"{gflop / (ms / 1000.0):.0f}", f"{1000.0 * gflop / rate:,.0f}"]
        lines.append(" | ".join(["", part, f"{ms:,.0f}", f"{100.0 * ms / total:.0f} %", *flops, ""]).strip())
    lines += ["", "| op | part | ms per update | calls per update |", "|---|---|---|---|"]
    for name, ms, calls in result["ops"][: result["top"]]:
        label = name if len(name) <= 60 else name[:57] + "..."
        lines.append(f"| `{label}` | {part_of(name)} | {ms:,.1f} | {calls:,} |")
    return "\n".join(lines)


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Build the model, time, profile and count one configuration."""
    import torch as th

    values: dict[str, Any] = {"precision": args.precision, "compile_networks": args.compile}
    if args.batch_size is not None:
        values["batch_size"] = args.batch_size
    if args.sequence_length is not None:
        values["sequence_length"] = args.sequence_length
    model = build(values, args.preset, args.seed, args.fill)
    for _ in range(args.warmup):
        one_update(model)
    times = [one_update(model) for _ in range(args.repeats)]
    parts, ops, profiled_ms = profile_update(model, args.updates)
    return {
        "torch": th.__version__,
        "threads": th.get_num_threads(),
        "cpu_capability": th.backends.cpu.get_cpu_capability(),
        "preset": args.preset,
        "batch": model.batch_size,
        "seq": model.sequence_length,
        "settings": values,
        "repeats": args.repeats,
        "update_ms": 1000.0 * statistics.median(times),
        "profiled_ms": profiled_ms,
        "parts": parts,
        "ops": ops,
        "top": args.top,
        "gflop": count_flops(model),  # last: a dispatch mode over compiled code may recompile it
        "gemm_gflops": gemm_gflops(min_time=args.gemm_time)[th.get_num_threads()],
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--batch-size", type=int, default=None, help="B (default: the preset's)")
    parser.add_argument("--sequence-length", type=int, default=None, help="T (default: the preset's)")
    parser.add_argument("--precision", default="auto", choices=["auto", "float32", "bfloat16"])
    parser.add_argument("--compile", action="store_true", help="compile_networks=True")
    parser.add_argument("--warmup", type=int, default=3, help="updates before timing (compile happens here)")
    parser.add_argument("--repeats", type=int, default=5, help="timed updates, without the profiler")
    parser.add_argument("--updates", type=int, default=2, help="profiled updates")
    parser.add_argument("--top", type=int, default=15, help="ops listed by self time")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fill", type=int, default=1024, help="random env steps in the buffer first")
    parser.add_argument("--gemm-time", type=float, default=1.0, help="seconds of the reference GEMM")
    parser.add_argument("--json", default=None, help="also write every number to this file")
    args = parser.parse_args(argv)
    if args.warmup < 0 or args.repeats < 1 or args.updates < 1 or args.top < 0:
        parser.error("need --warmup >= 0, --repeats >= 1, --updates >= 1 and --top >= 0")
    result = measure(args)
    print(
        f"torch {result['torch']}, {result['threads']} threads, {result['cpu_capability']}, preset "
        f"{result['preset']}, {result['batch']} x {result['seq']}, settings {result['settings']}"
    )
    print(report(result))
    write_json(result, args.json)


if __name__ == "__main__":
    main()
