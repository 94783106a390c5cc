"""``python -m sb3_raif.report preferences MODEL ENV --out FILE.png``: the paper's Figure 3 for a saved
model (:mod:`sb3_raif.diagnostics.figures`)."""

from __future__ import annotations

import argparse

from sb3_raif.report.saved_model import on_saved_model

__all__ = ["preferences_main"]


def preferences_main(argv: list[str]) -> int:
    """``python -m sb3_raif.report preferences MODEL ENV --out FILE.png``."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_raif.report preferences",
        description="The paper's Figure 3 for a saved model: observations of one episode over the "
        "goal images CRSPP decodes for them.",
    )
    parser.add_argument(
        "model", help="a saved RAIF .zip (model.save, the zoo's best_model.zip, a checkpoint)"
    )
    parser.add_argument(
        "env", help="gymnasium env id with the model's observation space, e.g. sb3_raif/PixelMountainCar-v0"
    )
    parser.add_argument("--out", default="preferences.png", help="output PNG (preferences.png)")
    parser.add_argument(
        "--mode", nargs="+", choices=("posterior", "ahead", "open_loop"), default=["posterior"],
        help="one goal row per mode: posterior (a goal per observation), ahead (the preference "
        "rollout --horizon steps ahead of each observation), open_loop (5 context steps, then the "
        "preference rollout)",
    )  # fmt: skip
    parser.add_argument(
        "--horizon", type=int, default=None, help="rollout steps of --mode ahead (the model's horizon)"
    )
    parser.add_argument(
        "--decoder", choices=("auto", "preference", "world_model"), default="auto",
        help="what renders the goals: the auxiliary preference decoder (preference; a model trained "
        "with CRSPP, as by default), the world model's decoder (world_model), "
        "or the first where the model has it (auto)",
    )  # fmt: skip
    parser.add_argument("--frames", type=int, default=10, help="columns: evenly spaced time steps (10)")
    parser.add_argument("--scale", type=int, default=2, help="pixel upscaling factor (2)")
    parser.add_argument("--max-steps", type=int, default=None, help="cut the episode after this many steps")
    parser.add_argument("--seed", type=int, default=0, help="env reset seed (0)")
    parser.add_argument(
        "--stochastic", action="store_true", help="sample actions instead of the actor's mode"
    )
    parser.add_argument("--device", default="auto", help="torch device (auto)")
    parser.add_argument(
        "--fit-crspp", type=int, default=0, metavar="UPDATES",
        help="diagnosis: first train CRSPP alone on the model's seed data for UPDATES steps (the "
        "saved model is not changed; sb3_raif.diagnostics.preference_fit)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    from sb3_raif.diagnostics.figures import preference_alignment, preference_figure

    def draw(model, env):
        if args.fit_crspp:
            from sb3_raif.diagnostics.preference_fit import fit_preferences

            fit_preferences(model, args.fit_crspp, log_every=max(args.fit_crspp // 4, 1))
        path, episode = preference_figure(
            model, env, args.out, args.mode, args.frames, args.scale,
            deterministic=not args.stochastic, max_steps=args.max_steps, seed=args.seed,
            horizon=args.horizon, decoder=args.decoder,
        )  # fmt: skip
        return path, episode, preference_alignment(model, episode)

    ok, result = on_saved_model(args.model, args.env, args.device, draw)
    if not ok:
        return 2
    path, episode, alignment = result
    outcome = "succeeded" if episode.success else "did not succeed"
    rows = ", ".join(["observations", *args.mode])
    print(f"wrote {path} (rows: {rows}; episode of {len(episode.actions)} steps {outcome})")
    print(
        "CRSPP posterior vs the world model's, mean over the episode: "
        + ", ".join(f"{key} {value:.4g}" for key, value in alignment.items())
    )
    return 0
