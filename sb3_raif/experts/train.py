"""Train (or just evaluate) an expert on a state twin, with rl-zoo3's hyperparameter machinery.

``python -m sb3_raif.experts train --env sb3_raif/PixelMountainCar-State-v0 --algo ppo`` reads
``sb3_raif/zoo/hyperparams/ppo.yml`` (rl-zoo3 format: one block per env id, else the ``default``
block), builds the envs and the model with rl-zoo3's
:class:`~rl_zoo3.exp_manager.ExperimentManager` (schedules, ``normalize``, ``policy_kwargs`` strings,
``n_envs``, action noise, wrappers and callbacks exactly as rl-zoo3 reads them), trains it with a
progress bar, evaluates it and writes into the expert directory (default
``$SB3_RAIF_EXPERTS/<env name>/<algo>/``, see :func:`sb3_raif.experts.expert_dir`):

* ``model.zip``: the SB3 model; ``vecnormalize.pkl``: its ``VecNormalize`` statistics when used
* ``expert.json``: success rate, mean return, episodes, timesteps, wall time, hyperparameters
* ``config.yml``, ``args.yml``, ``command.txt``: rl-zoo3's record of the run
* ``episodes.csv`` (+ ``episodes.meta.json``): every training episode, for ``python -m sb3_raif.report``
* ``0.monitor.csv`` ...: SB3 Monitor logs

``--algo scripted`` (Meta-World's scripted policies) and ``--algo heuristic`` (mountain car energy
pumping) train nothing: they are evaluated and get an ``expert.json``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from sb3_raif.experts.experts import (
    BUILTIN_EXPERTS,
    INFO_FILE,
    MODEL_FILE,
    VECNORMALIZE_FILE,
    Expert,
    expert_dir,
    load_expert,
    state_env_id,
)

__all__ = ["default_conf_file", "evaluate_expert", "train_expert"]

#: Files a training run writes into the expert directory (removed before a new run there).
RUN_FILES = (
    MODEL_FILE,
    VECNORMALIZE_FILE,
    INFO_FILE,
    "episodes.csv",
    "episodes.meta.json",
    "config.yml",
    "args.yml",
    "command.txt",
    "best_model.zip",
    "evaluations.npz",
)


def default_conf_file(algo: str) -> Path:
    """The hyperparameter file of ``algo``: this package's ``sb3_raif/zoo/hyperparams/<algo>.yml``,
    else ``./zoo_hyperparams/<algo>.yml`` (:func:`sb3_raif.hyperparams.hyperparams_file`)."""
    from sb3_raif.hyperparams import hyperparams_file

    return hyperparams_file(algo)


def evaluate_expert(
    expert: Expert | str | os.PathLike, env_id: str, n_episodes: int = 50, seed: int = 10_000
) -> dict[str, Any]:
    """Evaluate an expert on the state twin with SB3's ``evaluate_policy`` (deterministic actions).

    :param expert: an :class:`~sb3_raif.experts.Expert` or what :func:`~sb3_raif.experts.load_expert` takes
    :param env_id: pixel or state env id (the expert runs on the state twin)
    :param n_episodes: episodes to evaluate
    :param seed: seed of the evaluation env (different from the training seeds)
    :return: ``success_rate`` (share of episodes with a success step), ``mean_return``, ``std_return``,
        ``mean_length``, ``episodes``, ``eval_wall_time_s``
    """
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    twin = state_env_id(env_id)
    if not isinstance(expert, Expert):
        expert = load_expert(expert, twin)
    venv = make_vec_env(twin, n_envs=1, seed=seed)
    successes: list[bool] = []
    current = np.zeros(venv.num_envs, dtype=bool)

    def on_step(local_vars: dict, _globals: dict) -> None:
        i = local_vars["i"]
        current[i] |= bool(local_vars["info"].get("is_success", False))
        if local_vars["done"]:
            successes.append(bool(current[i]))
            current[i] = False

    start = time.time()
    # With return_episode_rewards, evaluate_policy returns the lists of episode returns and lengths.
    episodes: Any = evaluate_policy(
        expert,  # type: ignore[arg-type]  # an Expert has predict() with SB3's signature
        venv,
        n_eval_episodes=n_episodes,
        deterministic=True,
        return_episode_rewards=True,
        callback=on_step,
    )
    returns, lengths = episodes
    venv.close()
    return {
        "success_rate": float(np.mean(successes)),
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_length": float(np.mean(lengths)),
        "episodes": len(returns),
        "eval_seed": seed,
        "eval_wall_time_s": round(time.time() - start, 2),
    }


def _versions() -> dict[str, str]:
    from sb3_raif.common.provenance import versions

    return versions()


_INFO_ORDER = ("env_id", "algo", "success_rate", "mean_return", "std_return", "mean_length", "episodes",
               "timesteps", "wall_time_s", "eval_wall_time_s", "seed", "eval_seed")  # fmt: skip


def _write_info(folder: Path, info: dict[str, Any]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    ordered = {k: info[k] for k in _INFO_ORDER if k in info} | {
        k: v for k, v in info.items() if k not in _INFO_ORDER
    }
    (folder / INFO_FILE).write_text(json.dumps(ordered, indent=2, default=str) + "\n")


def _clean(folder: Path) -> None:
    for name in RUN_FILES:
        (folder / name).unlink(missing_ok=True)
    for monitor in folder.glob("*.monitor.csv"):
        monitor.unlink()


def _check_box_actions(env_id: str) -> None:
    """An expert here makes seed data for continuous-action agents: refuse other action spaces now,
    not after training (its evaluation clips actions to a Box)."""
    import gymnasium as gym

    probe = gym.make(env_id)
    try:
        space = probe.action_space
    finally:
        probe.close()
    if not isinstance(space, gym.spaces.Box):
        raise ValueError(
            f"{env_id} acts in {space}: an expert here needs a Box action space (continuous actions)"
        )


def train_expert(
    env_id: str,
    algo: str = "ppo",
    *,
    n_timesteps: int | None = None,
    seed: int = 0,
    out: str | os.PathLike | None = None,
    conf_file: str | os.PathLike | None = None,
    hyperparams: dict[str, Any] | None = None,
    eval_episodes: int = 50,
    eval_freq: int = -1,
    progress: bool = True,
    verbose: int = 1,
    device: str = "cpu",
    tensorboard_log: str = "",
    args: argparse.Namespace | None = None,
) -> dict[str, Any]:
    """Train an SB3 expert on the state twin of ``env_id`` (or evaluate a built-in one) and save it.

    :param env_id: a state twin id (a pixel ``sb3_raif`` id is mapped to its twin)
    :param algo: an rl-zoo3 algorithm (``ppo``, ``sac``, ``td3``, ``tqc``, ...), ``scripted`` or ``heuristic``
    :param n_timesteps: override the file's ``n_timesteps``
    :param seed: seed of training (env and model)
    :param out: the expert directory; default :func:`~sb3_raif.experts.expert_dir` of ``(env_id, algo)``
    :param conf_file: rl-zoo3 style hyperparameter file; default :func:`default_conf_file`
    :param hyperparams: overrides of single hyperparameters (rl-zoo3's ``--hyperparams``)
    :param eval_episodes: episodes of the final evaluation (written to ``expert.json``)
    :param eval_freq: rl-zoo3's periodic ``EvalCallback`` every ``eval_freq`` steps (-1: off); it keeps
        ``best_model.zip`` in the expert directory
    :param progress: show a progress bar
    :param verbose: verbosity of rl-zoo3 and the model
    :param device: torch device
    :param tensorboard_log: TensorBoard folder ("" for none)
    :param args: the CLI arguments, recorded by rl-zoo3 in ``args.yml``
    :return: the contents of ``expert.json``
    """
    if n_timesteps is not None and n_timesteps < 1:
        raise ValueError(f"n_timesteps must be >= 1 (None: the hyperparameter file's), got {n_timesteps}")
    twin = state_env_id(env_id)
    _check_box_actions(twin)
    if twin != env_id and verbose:
        print(f"{env_id} is a pixel env: training on its state twin {twin}")
    algo = algo.lower()
    folder = Path(out) if out is not None else expert_dir(twin, algo)

    if algo in BUILTIN_EXPERTS:
        expert = load_expert(algo, twin)  # raises for a suite without this expert
        if verbose:
            print(f"Evaluating the {algo} expert on {twin} ({eval_episodes} episodes)")
        result = evaluate_expert(expert, twin, eval_episodes, seed=10_000 + seed)
        info: dict[str, Any] = {
            "env_id": twin,
            "algo": algo,
            **result,
            "timesteps": 0,
            "wall_time_s": 0.0,
            "seed": seed,
            "created": datetime.datetime.now().isoformat(timespec="seconds"),
            "versions": _versions(),
        }
        _clean(folder)
        _write_info(folder, info)
        return info

    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import ALGOS
    from stable_baselines3.common.utils import set_random_seed

    from sb3_raif.common.metrics_callback import EpisodeMetricsCallback, default_offset

    if algo not in ALGOS:
        raise ValueError(
            f"unknown algorithm {algo!r}; choose one of {', '.join(sorted(ALGOS))} (rl-zoo3's) "
            f"or {', '.join(BUILTIN_EXPERTS)} (no training)"
        )
    conf = Path(conf_file) if conf_file is not None else default_conf_file(algo)
    if not conf.exists():
        raise FileNotFoundError(f"hyperparameter file {conf} does not exist")
    if args is None:
        args = argparse.Namespace(
            env=twin,
            algo=algo,
            n_timesteps=n_timesteps,
            seed=seed,
            out=str(folder),
            conf_file=str(conf),
            hyperparams=hyperparams,
        )

    set_random_seed(seed)
    folder.mkdir(parents=True, exist_ok=True)
    _clean(folder)
    exp = ExperimentManager(
        args,
        algo,
        twin,
        log_folder=str(folder.parent),
        tensorboard_log=tensorboard_log,
        n_timesteps=int(n_timesteps or 0),
        eval_freq=eval_freq,
        n_eval_episodes=min(eval_episodes, 10),
        hyperparams=hyperparams,
        seed=seed,
        log_interval=-1,
        verbose=verbose,
        device=device,
        config=str(conf),
        show_progress=progress,
    )
    # rl-zoo3 would write into <log folder>/<algo>/<env>_<run>/; the expert directory is fixed instead.
    exp.save_path = exp.params_path = str(folder)
    setup = exp.setup_experiment()
    assert setup is not None, "rl-zoo3 returns no model only when optimizing hyperparameters"
    model, saved_hyperparams = setup
    offset = default_offset(twin)
    exp.callbacks.append(
        EpisodeMetricsCallback(folder / "episodes.csv", offset=0.0 if offset is None else offset, env_id=twin)
    )
    start = time.time()
    exp.learn(model)
    wall = time.time() - start
    model.save(folder / MODEL_FILE)
    files = {"model": MODEL_FILE}
    vec_normalize = model.get_vec_normalize_env()
    if vec_normalize is not None:
        vec_normalize.save(str(folder / VECNORMALIZE_FILE))
        files["vecnormalize"] = VECNORMALIZE_FILE

    info = {
        "env_id": twin,
        "algo": algo,
        "timesteps": int(model.num_timesteps),
        "wall_time_s": round(wall, 2),
        "seed": seed,
        "files": files,
    }
    _write_info(folder, info)  # load_expert below reads the algo from it
    if verbose:
        print(f"Trained {algo} on {twin}: {model.num_timesteps} steps in {wall:.1f} s; evaluating")
    result = evaluate_expert(load_expert(folder, twin), twin, eval_episodes, seed=10_000 + seed)
    info = {
        **info,
        **result,
        "conf_file": str(conf),
        "hyperparams": dict(saved_hyperparams),
        "created": datetime.datetime.now().isoformat(timespec="seconds"),
        "versions": _versions(),
    }
    _write_info(folder, info)
    return info
