"""``python -m sb3_raif.experts train|collect|evaluate|list``: experts and seed data (docs/experts.md).

Examples::

    python -m sb3_raif.experts train --env sb3_raif/PixelMountainCar-State-v0 --algo ppo
    python -m sb3_raif.experts train --env sb3_raif/MetaWorld-reach-State-v0 --algo scripted
    python -m sb3_raif.experts collect --env sb3_raif/PixelMountainCar-v0 --expert ppo --steps 1000 \\
        --dataset-id sb3_raif/mountain-car-expert-v0
    python -m sb3_raif.experts seed --env sb3_raif/MetaWorld-reach-v0   # the suite's expert + its data
    python -m sb3_raif.experts evaluate --env sb3_raif/PixelMountainCar-State-v0 --expert heuristic
    python -m sb3_raif.experts evaluate --env sb3_raif/MetaWorld-reach-v0 --expert random   # chance level
    python -m sb3_raif.experts list
"""

from __future__ import annotations

import argparse
import json
import sys


def _store_dict():
    try:
        from rl_zoo3.utils import StoreDict
    except ImportError:  # pragma: no cover - rl-zoo3 is needed for training anyway
        return None

    class CheckedStoreDict(StoreDict):
        """rl-zoo3's ``key:value`` parser, whose errors become a usage error naming the items."""

        def __call__(self, parser, namespace, values, option_string=None):  # type: ignore[no-untyped-def]
            try:
                super().__call__(parser, namespace, values, option_string)
            except Exception as error:  # the user's expressions can raise anything
                parser.error(
                    f"{option_string} {' '.join(values)}: expected key:value items with Python values, "
                    f"e.g. learning_rate:0.001 ({type(error).__name__}: {error})"
                )

    return CheckedStoreDict


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sb3_raif.experts", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    train = sub.add_parser("train", help="train an SB3 expert on a state twin (or evaluate a built-in one)")
    train.add_argument("--env", required=True, help="state twin id (a pixel sb3_raif id maps to its twin)")
    train.add_argument(
        "--algo", default="ppo", help="ppo (default), sac, any rl-zoo3 algorithm, scripted, heuristic"
    )
    train.add_argument("-n", "--n-timesteps", type=int, default=None, help="override the file's n_timesteps")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument(
        "--out", default=None, help="expert directory (default $SB3_RAIF_EXPERTS/<env>/<algo>/)"
    )
    train.add_argument(
        "-conf",
        "--conf-file",
        default=None,
        help="hyperparameter file (default sb3_raif/zoo/hyperparams/<algo>.yml)",
    )
    train.add_argument(
        "-params",
        "--hyperparams",
        type=str,
        nargs="+",
        action=_store_dict(),
        default=None,
        help="override hyperparameters, rl-zoo3 style: learning_rate:0.001 n_envs:8",
    )
    train.add_argument("--eval-episodes", type=int, default=50, help="episodes of the final evaluation")
    train.add_argument(
        "--eval-freq", type=int, default=-1, help="rl-zoo3 EvalCallback every N steps (-1: off)"
    )
    train.add_argument("--device", default="cpu")
    train.add_argument("-tb", "--tensorboard-log", default="", help="TensorBoard folder")
    train.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    train.add_argument("--verbose", type=int, default=1)

    collect = sub.add_parser("collect", help="record an expert on a pixel env into a Minari dataset")
    collect.add_argument("--env", required=True, help="pixel env id, e.g. sb3_raif/PixelMountainCar-v0")
    collect.add_argument(
        "--expert", required=True, help="expert path, algorithm name (ppo, sac), scripted or heuristic"
    )
    collect.add_argument(
        "--steps", type=int, default=1000, help="agent steps (whole episodes: stops at the next episode end)"
    )
    collect.add_argument(
        "--dataset-id",
        required=True,
        help="Minari id, e.g. sb3_raif/mountain-car-expert-v0 (-v0 added when missing)",
    )
    collect.add_argument("--seed", type=int, default=0)
    collect.add_argument(
        "--epsilon", type=float, default=0.0, help="share of steps with a random action (is_expert=False)"
    )
    collect.add_argument(
        "--overwrite", action="store_true", help="replace an existing local dataset of that id"
    )
    collect.add_argument(
        "--data-format", default=None, choices=["hdf5", "arrow"], help="Minari storage format (default hdf5)"
    )
    collect.add_argument(
        "--jpeg-only", action="store_true", help="do not keep exact frames in infos['pixels']"
    )
    collect.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    seed = sub.add_parser(
        "seed", help="make an env's seed data with its suite's expert (trained first when missing)"
    )
    seed.add_argument("--env", required=True, help="pixel env id, e.g. sb3_raif/MetaWorld-reach-v0")
    seed.add_argument("--dataset-id", default=None, help="Minari id (default: the suite's, e.g. "
                      "sb3_raif/metaworld-reach-expert-v0)")  # fmt: skip
    seed.add_argument("--steps", type=int, default=None, help="expert steps (default: the suite's)")
    seed.add_argument("--seed", type=int, default=0)
    seed.add_argument("--no-progress", action="store_true", help="hide the progress bars")

    evaluate = sub.add_parser("evaluate", help="evaluate an expert on the state twin")
    evaluate.add_argument("--env", required=True)
    evaluate.add_argument(
        "--expert",
        required=True,
        help="expert path, algorithm name, scripted, heuristic or random (the chance level)",
    )
    evaluate.add_argument("--episodes", type=int, default=50)
    evaluate.add_argument("--seed", type=int, default=10_000)

    sub.add_parser("list", help="list the experts in the experts root")
    return parser


def _list_experts() -> int:
    from sb3_raif.experts.experts import INFO_FILE, experts_root

    root = experts_root()
    infos = sorted(root.glob(f"*/*/{INFO_FILE}"))
    if not infos:
        print(f"no experts under {root.resolve()}")
        return 0
    print(f"experts under {root.resolve()}:")
    print(f"{'env':45s} {'algo':10s} {'success':>8s} {'return':>9s} {'steps':>9s} {'train s':>8s}")
    for path in infos:
        info = json.loads(path.read_text())
        print(
            f"{info.get('env_id', path.parts[-3]):45s} {info.get('algo', path.parts[-2]):10s} "
            f"{info.get('success_rate', float('nan')):8.2f} {info.get('mean_return', float('nan')):9.2f} "
            f"{info.get('timesteps', 0):9d} {info.get('wall_time_s', 0.0):8.1f}"
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "train":
            from sb3_raif.experts.train import train_expert

            info = train_expert(
                args.env,
                args.algo,
                n_timesteps=args.n_timesteps,
                seed=args.seed,
                out=args.out,
                conf_file=args.conf_file,
                hyperparams=args.hyperparams,
                eval_episodes=args.eval_episodes,
                eval_freq=args.eval_freq,
                progress=not args.no_progress,
                verbose=args.verbose,
                device=args.device,
                tensorboard_log=args.tensorboard_log,
                args=args,
            )
            summary = {
                k: info[k]
                for k in (
                    "env_id",
                    "algo",
                    "success_rate",
                    "mean_return",
                    "episodes",
                    "timesteps",
                    "wall_time_s",
                )
            }
            print(json.dumps(summary))
        elif args.command == "collect":
            from sb3_raif.experts.collect import collect_dataset

            dataset = collect_dataset(
                args.env,
                args.expert,
                args.steps,
                args.dataset_id,
                seed=args.seed,
                epsilon=args.epsilon,
                lossless=not args.jpeg_only,
                overwrite=args.overwrite,
                data_format=args.data_format,
                progress=not args.no_progress,
            )
            meta = dataset.storage.metadata.get("sb3_raif", {})
            print(
                f"dataset {dataset.id}: {dataset.total_episodes} episodes, {dataset.total_steps} steps, "
                f"at {dataset.storage.data_path.parent}; expert success rate "
                f"{meta.get('expert_success_rate', float('nan')):.2f}, "
                f"mean return {meta.get('mean_return', float('nan')):.1f}"
            )
        elif args.command == "seed":
            from sb3_raif.experts.seed_data import ensure_seed_data

            dataset_id = ensure_seed_data(
                args.env, args.dataset_id, args.steps, seed=args.seed, progress=not args.no_progress
            )
            print(f"seed data of {args.env}: {dataset_id}")
        elif args.command == "evaluate":
            from sb3_raif.experts.train import evaluate_expert

            print(json.dumps(evaluate_expert(args.expert, args.env, args.episodes, seed=args.seed)))
        else:
            return _list_experts()
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
