"""How fast can a fresh critic fit a trained agent's lambda-returns? The two-hot critic (the authors'
code) beside the paper's squared-error critic (eq. 9), at several learning rates.

    python experiments/mountain_car/critic_fit.py MODEL.zip BUFFER.pkl > critic_fit.md

The notes page: ``docs/notes/critic.md``. The agent's own updates are replayed without optimiser
steps (``objective_terms.rollout_terms``) to get the imagined states and lambda-returns of three
batches. A fresh critic of each kind is trained on the first two, alternately, with the agent's own
critic loss (``Behavior.critic_loss``: eq. 9 and
the slow-critic regulariser) and settings (Adam epsilon, gradient clip, slow critic EMA), and judged
on the third: the lambda-returns are fixed here, so this measures how many updates the critic needs
to follow its targets, not the whole loop.
"""

from __future__ import annotations

import argparse

import torch as th

import sb3_raif  # noqa: F401  (env ids)
from sb3_raif import RAIF
from sb3_raif.diagnostics.objective_terms import rollout_terms
from sb3_raif.raif.behavior import Behavior

STEPS = (0, 100, 200, 400, 600)
RUNS = [("twohot", 3e-5), ("twohot", 3e-4), ("twohot", 1e-3), ("mse", 3e-5), ("mse", 3e-4), ("mse", 1e-3)]


def imagined_batches(model: RAIF, count: int) -> list[dict[str, th.Tensor]]:
    """``feat`` (H+1, N, F) of the start and imagined states, their ``return`` (H, N) and ``weight``
    (H+1, N), as ``Behavior.losses`` has them."""
    batches = []
    with th.no_grad():
        for update in range(count):
            traj = rollout_terms(model, update).trajectory
            batches.append({key: traj[key] for key in ("feat", "return", "weight")})
    return batches


def fit(
    model: RAIF, batches: list[dict[str, th.Tensor]], kind: str, lr: float, steps: tuple[int, ...] = STEPS
) -> list[tuple[float, float, float]]:
    """(mean value, RMSE, correlation) on the held-out batch at each of ``steps``."""
    preset = model.policy.preset.replace(critic_loss=kind)
    th.manual_seed(0)
    behavior = Behavior(preset, batches[0]["feat"].shape[-1], model.policy.action_dim)
    params = list(behavior.critic_parameters())
    optimizer = th.optim.Adam(params, lr=lr, eps=preset.critic_eps)
    held_out, rows = batches[-1], []
    for step in range(steps[-1] + 1):
        if step in steps:
            with th.no_grad():
                value = behavior.critic(held_out["feat"][:-1]).mean().flatten()
                target = held_out["return"].flatten()
                rmse = float((value - target).square().mean().sqrt())
                corr = float(th.corrcoef(th.stack([value, target]))[0, 1]) if value.std() > 0 else 0.0
                rows.append((float(value.mean()), rmse, corr))
        batch = batches[step % (len(batches) - 1)]
        loss = behavior.critic_loss(batch["feat"], batch["return"], batch["weight"])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        th.nn.utils.clip_grad_norm_(params, preset.critic_clip)
        optimizer.step()
        behavior.update_slow()
    return rows


def main(model_path: str, buffer_path: str, steps: tuple[int, ...] = STEPS) -> None:
    th.set_num_threads(1)
    model = RAIF.load(model_path, device="cpu")
    model.load_replay_buffer(buffer_path)
    model.policy.set_training_mode(False)
    batches = imagined_batches(model, 3)
    target = batches[-1]["return"]
    with th.no_grad():
        own = float(model.policy.behavior.critic(batches[-1]["feat"][:-1]).mean().mean())
    print(f"Held-out lambda-returns: mean {float(target.mean()):.2f}, std {float(target.std()):.2f} "
          f"({target.numel()} imagined states); the agent's own critic there: "
          f"{own:.2f}.\n")  # fmt: skip
    print("| critic | lr | " + " | ".join(f"{s} updates" for s in steps[1:]) + " |")
    print("|---|---|" + "---|" * (len(steps) - 1))
    for kind, lr in RUNS:
        rows = fit(model, batches, kind, lr, steps)
        cells = [f"{mean:+.2f} / {rmse:.2f} / {corr:.2f}" for mean, rmse, corr in rows[1:]]
        print(f"| {kind} | {lr:g} | " + " | ".join(cells) + " |", flush=True)
    print("\nEach cell: the fresh critic's mean value / RMSE / correlation with the held-out returns.")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("model", help="a saved RAIF (.zip)")
    parser.add_argument("buffer", help="its replay buffer (.pkl): rl_model_replay_buffer_<steps>_steps.pkl")
    args = parser.parse_args()
    main(args.model, args.buffer)
