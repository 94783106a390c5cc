"""``python -m sb3_raif.zoo train|enjoy [rl-zoo3 flags]``: rl-zoo3 with RAIF and the dreamer baseline.

Examples::

    python -m sb3_raif.zoo train --algo raif --env sb3_raif/PixelMountainCar-v0 -n 20000 --seed 0
    python -m sb3_raif.zoo train --algo dreamer --env sb3_raif/PixelMountainCar-v0 -n 20000
    python -m sb3_raif.zoo train --algo raif --env sb3_raif/PixelMountainCar-v0 -n 400 \\
        -params "preset:'debug'" learning_starts:64
    python -m sb3_raif.zoo enjoy --algo raif --env sb3_raif/PixelMountainCar-v0 -f logs --no-render
    python -m sb3_raif.zoo train --algo raif --env sb3_raif/PixelMountainCar-v0 \\
        -i logs/raif/PixelMountainCar-v0_1/rl_model_10000_steps.zip   # continue a checkpoint

Every flag is rl-zoo3's (``python -m rl_zoo3.train --help``). Added: ``--gym-packages sb3_raif``
always, and for ``train`` this package's ``hyperparams/<algo>.yml`` unless ``-conf`` is given; ``-i``
with a checkpoint also loads the checkpoint's replay buffer (rl-zoo3 looks for
``replay_buffer.pkl`` only). Checkpoints with buffers come from
``-params callback:"[{'sb3_raif.common.checkpoints.KeepLastCheckpoints': dict(save_freq=10000,
save_path='ckpt')}]"`` (rl-zoo3's ``--save-freq`` saves models only). When
the env's block names seed data (``expert_data``) that is not in local Minari storage, it is made
first (:func:`sb3_raif.experts.seed_data.ensure_seed_data`), or the error says the one command that
makes it.
"""

from __future__ import annotations

import argparse
import sys

from sb3_raif.zoo import hyperparams_block, hyperparams_file, register_algos

USAGE = "usage: python -m sb3_raif.zoo {train,enjoy} [rl-zoo3 flags] (see python -m rl_zoo3.train --help)"


def _flag_value(args: list[str], *names: str) -> str | None:
    """The value of the last ``--name VALUE`` / ``--name=VALUE`` among ``args``."""
    value = None
    for i, arg in enumerate(args):
        for name in names:
            if arg == name and i + 1 < len(args):
                value = args[i + 1]
            elif arg.startswith(f"{name}="):
                value = arg.split("=", 1)[1]
    return value


def with_defaults(command: str, args: list[str]) -> list[str]:
    """rl-zoo3 arguments with this package's defaults added (gym package, hyperparameter file)."""
    args = list(args)
    if _flag_value(args, "--gym-packages") is None:
        args += ["--gym-packages", "sb3_raif"]
    if command == "train" and _flag_value(args, "-conf", "--conf-file") is None:
        algo = _flag_value(args, "--algo") or "ppo"
        args += ["--conf-file", str(hyperparams_file(algo))]
    return args


def _seed_data_of(args: list[str]) -> tuple[str, str] | None:
    """``(env id, dataset)`` when the run's hyperparameters name seed data, else None."""
    from rl_zoo3.utils import StoreDict

    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("-conf", "--conf-file")
    parser.add_argument("-params", "--hyperparams", nargs="+", action=StoreDict, default={})
    parser.add_argument("-i", "--trained-agent", default="")
    known, _ = parser.parse_known_args(args)
    if known.trained_agent or not known.conf_file:
        return None  # a continued run has its data in its replay buffer
    block = hyperparams_block(known.conf_file, known.env)
    dataset = known.hyperparams.get("expert_data", block.get("expert_data"))
    return (known.env, dataset) if dataset else None


def _load_checkpoint_buffers() -> None:
    """Make rl-zoo3's ``-i CHECKPOINT.zip`` also load that checkpoint's replay buffer.

    rl-zoo3 continues training from ``-i`` and loads ``replay_buffer.pkl`` of the same folder only; a
    checkpoint of :class:`~sb3_raif.common.checkpoints.KeepLastCheckpoints` (or SB3's
    ``CheckpointCallback(save_replay_buffer=True)``) keeps its buffer as
    ``<prefix>_replay_buffer_<steps>_steps.pkl`` beside the model, which this loads when there is no
    ``replay_buffer.pkl``. (rl-zoo3 has no hook for it, hence a wrapper of its loading method.)
    """
    from pathlib import Path

    from rl_zoo3.exp_manager import ExperimentManager

    from sb3_raif.common.checkpoints import checkpoint_of

    original = ExperimentManager._load_pretrained_agent
    if getattr(original, "_sb3_raif", False):
        return

    def load(self, hyperparams, env):
        model = original(self, hyperparams, env)
        checkpoint = checkpoint_of(self.trained_agent)
        own_buffer = Path(self.trained_agent).parent / "replay_buffer.pkl"
        if checkpoint is not None and checkpoint.replay_buffer is not None and not own_buffer.exists():
            print(f"Loading the checkpoint's replay buffer {checkpoint.replay_buffer}")
            model.load_replay_buffer(checkpoint.replay_buffer, truncate_last_traj=True)
        return model

    load._sb3_raif = True  # type: ignore[attr-defined]
    ExperimentManager._load_pretrained_agent = load  # type: ignore[method-assign]


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ("train", "enjoy"):
        print(USAGE, file=sys.stderr)
        raise SystemExit(2)
    try:
        command, args = argv[0], with_defaults(argv[0], argv[1:])
    except FileNotFoundError as error:  # no hyperparameter file for --algo
        print(f"error: {error}", file=sys.stderr)
        raise SystemExit(2) from None
    register_algos()
    import sb3_raif  # noqa: F401  (the env ids, before rl-zoo3 checks --env)

    if command == "train":
        needs = _seed_data_of(args)
        if needs is not None:
            from sb3_raif.experts.seed_data import SeedDataMissing, ensure_seed_data

            try:
                ensure_seed_data(*needs, train_missing=False)
            except SeedDataMissing as error:
                print(f"error: {error}", file=sys.stderr)
                raise SystemExit(2) from error
        _load_checkpoint_buffers()
        from rl_zoo3.train import train as run
    else:
        from rl_zoo3.enjoy import enjoy as run
    sys.argv = [f"python -m sb3_raif.zoo {command}", *args]
    run()


if __name__ == "__main__":
    main()
