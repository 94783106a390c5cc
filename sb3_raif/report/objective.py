"""``python -m sb3_raif.report objective MODEL ENV --buffer PKL``: the terms of a saved agent's G and
its heads' fit (:mod:`sb3_raif.diagnostics.objective_terms`); for DAIVPG and HimstAIF, their value
G(s, a) beside its replayed costs and their policy beside G (:mod:`sb3_raif.daivpg.efe_fit`)."""

from __future__ import annotations

import argparse

import numpy as np

from sb3_raif.report.saved_model import on_saved_model

__all__ = ["format_efe_fit", "format_head_fit", "format_objective_terms", "objective_main"]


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


def format_efe_fit(fit: dict[str, dict[str, float]], batch_shape: tuple[int, int], batches: int) -> str:
    """Markdown of :func:`~sb3_raif.daivpg.efe_fit.efe_fit`'s statistics (``batch_shape``:
    the ``(B, T)`` of the replayed batches)."""
    value, cost, action, policy = fit["value"], fit["cost"], fit["action"], fit["policy"]
    lines = [
        f"{int(value['transitions'])} replayed transitions ({batches} batches of {batch_shape[0]} x "
        f"{batch_shape[1]}); step cost {cost['mean']:+.4g} +- {cost['std']:.3g} (reward "
        f"{cost['reward_mean']:+.4g}, epistemic value {cost['epistemic_mean']:.4g} +- "
        f"{cost['epistemic_std']:.3g}).",
        "",
        "| G(s, a) of the replayed actions | mean | std | RMSE | corr |",
        "|---|---|---|---|---|",
        f"| G | {value['mean']:+.4g} | {value['std']:.3g} | | |",
        f"| the window's discounted cost-to-go | {value['return_mean']:+.4g} | {value['return_std']:.3g} "
        f"| {value['rmse']:.3g} | {_corr_cell(value['corr'])} |",
        f"| the one-step TD target | {value['target_mean']:+.4g} | | {value['td_rmse']:.3g} "
        f"| {_corr_cell(value['td_corr'])} |",
        "",
        f"G over uniform actions at one state: std {action['over_actions_std']:.3g}; over states: std "
        f"{action['over_states_std']:.3g} (ratio {action['ratio']:.3g}).",
        f"The policy's mode: G {policy['mode_minus_uniform']:+.3g} against the uniform actions' mean, "
        f"{policy['mode_minus_replayed']:+.3g} against the replayed action; a share "
        f"{policy['lower_share']:.2f} of uniform actions has a lower G (0: the lowest there is; 0.5: "
        f"a random action's); actor std {policy['actor_std']:.3g}.",
    ]
    return "\n".join(lines)


def objective_main(argv: list[str]) -> int:
    """``python -m sb3_raif.report objective MODEL ENV --buffer PKL``."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_raif.report objective",
        description="Each term of G (reward, CRSPP similarity, -IG; eq. 7) over imagined rollouts of "
        "a saved agent's replay buffer, beside the return scale its advantages are divided by, and "
        "how close the reward head, continue head and critic are to their targets. For DAIVPG and "
        "HimstAIF: their value G(s, a) beside the replayed costs and how their policy follows it.",
    )
    parser.add_argument("model", help="a saved RAIF, Dreamer, DAIVPG or HimstAIF .zip")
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
    from sb3_raif.daivpg.efe_fit import efe_fit
    from sb3_raif.daivpg.policies import EFEPolicy
    from sb3_raif.diagnostics.objective_terms import replay_diagnostics

    def diagnose(model, _env):
        model.load_replay_buffer(args.buffer)
        if isinstance(model.policy, EFEPolicy):
            fit = efe_fit(model, args.batches, seed=args.seed)
            return format_efe_fit(fit, (model.batch_size, model.sequence_length), args.batches)
        model.set_random_seed(args.seed)
        stats, fit = replay_diagnostics(model, args.batches)
        return format_objective_terms(stats) + "\n\n" + format_head_fit(fit)

    ok, text = on_saved_model(args.model, args.env, args.device, diagnose)
    if not ok:
        return 2
    print(text)
    return 0
