"""``python -m sb3_raif.report objective MODEL ENV --buffer PKL``: the terms of a saved agent's G and
its heads' fit (:mod:`sb3_raif.diagnostics.objective_terms`)."""

from __future__ import annotations

import argparse

import numpy as np

from sb3_raif.report.saved_model import on_saved_model

__all__ = ["format_head_fit", "format_objective_terms", "objective_main"]


def _corr_cell(corr: float) -> str:
    return f"{corr:+.3f}" if np.isfinite(corr) else "none (constant)"


def format_objective_terms(stats: dict[str, dict[str, float]]) -> str:
    """A Markdown table of :func:`~sb3_raif.diagnostics.objective_terms.objective_terms`' statistics."""
    lines = [
        "| term of G | mean per step | std per step | std of its sum over H | of the return scale S "
        "| corr with G |",
        "|---|---|---|---|---|---|",
    ]
    for name, row in stats.items():
        lines.append(
            f"| {name} | {row['mean']:+.4f} | {row['std']:.4f} | {row['horizon_std']:.4f} "
            f"| {row['of_scale']:.3f} | {_corr_cell(row['corr'])} |"
        )
    return (
        "\n".join(lines)
        + f"\n\nS (the return scale the advantages are divided by): {stats['G']['scale']:.4f}"
    )


def format_head_fit(fit: dict[str, dict[str, float]]) -> str:
    """A Markdown table of :func:`~sb3_raif.diagnostics.objective_terms.head_fit`'s statistics."""
    what = {
        "reward": "reward head on replayed rows vs their rewards",
        "continue": "continue head on replayed rows vs their continue flags",
        "critic": "critic v(s_t) on imagined steps vs their lambda-returns",
    }
    lines = [
        "| head | prediction mean (std) | target mean (std) | RMSE | corr |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {what.get(name, name)} | {row['pred_mean']:+.4f} ({row['pred_std']:.4f}) "
        f"| {row['target_mean']:+.4f} ({row['target_std']:.4f}) | {row['rmse']:.4f} "
        f"| {_corr_cell(row['corr'])} |"
        for name, row in fit.items()
    ]
    cont = fit["continue"]
    if cont["terminal_rows"] > 0:
        tail = (
            f"{int(cont['terminal_rows'])} replayed rows end an episode; the continue head gives them "
            f"{cont['pred_at_terminal']:.3f} on average (1 = continues)."
        )
    else:
        tail = "No replayed row ends an episode."
    return "\n".join(lines) + "\n\n" + tail


def objective_main(argv: list[str]) -> int:
    """``python -m sb3_raif.report objective MODEL ENV --buffer PKL``."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_raif.report objective",
        description="Each term of G (reward, CRSPP similarity, -IG; eq. 7) over imagined rollouts of "
        "a saved agent's replay buffer, beside the return scale its advantages are divided by, and "
        "how close the reward head, continue head and critic are to their targets.",
    )
    parser.add_argument("model", help="a saved RAIF or Dreamer .zip")
    parser.add_argument("env", help="gymnasium env id with the model's observation space")
    parser.add_argument(
        "--buffer", required=True,
        help="its replay buffer (save_replay_buffer; the benchmark's "
        "rl_model_replay_buffer_<steps>_steps.pkl)",
    )  # fmt: skip
    parser.add_argument("--batches", type=int, default=8, help="replayed B x T batches (8)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the batch sampling and rollouts (0)")
    parser.add_argument("--device", default="auto", help="torch device (auto)")
    args = parser.parse_args(argv)
    from sb3_raif.diagnostics.objective_terms import replay_diagnostics

    def diagnose(model, _env):
        model.load_replay_buffer(args.buffer)
        model.set_random_seed(args.seed)
        return replay_diagnostics(model, args.batches)

    ok, result = on_saved_model(args.model, args.env, args.device, diagnose)
    if not ok:
        return 2
    stats, fit = result
    print(format_objective_terms(stats))
    print()
    print(format_head_fit(fit))
    return 0
