"""Multi-run benchmarks on Ray: every (algorithm, env, seed) a Ray task running the zoo's training.

Usage::

    python -m sb3_raif.benchmark --algos raif,dreamer,ppo,sac --envs sb3_raif/PixelMountainCar-v0 \\
        --seeds 3 --steps 20000 --out results/mc [--address ray://head:10001] \\
        [--cpus-per-run 1] [--gpus-per-run 0] [-tb TENSORBOARD_ROOT] [-params key:value ...]
    python -m sb3_raif.report results/mc --out docs/results

Without ``--address`` Ray starts inside this process's machine (its embedded default); with one it
joins that cluster (``auto`` for the local cluster of ``ray start``). Each run is
:func:`sb3_raif.zoo.runner.run` in ``<out>/<algo>/<env name>_<seed>/`` (rl-zoo3's layout): a finished
run (its ``done.json``) is skipped on rerun, an interrupted one resumes from its newest checkpoint,
one finished with fewer env steps than ``--steps`` goes on from its end (to try a larger budget),
and a failed run is retried once (Ray's task retry, which resumes too) and reported while the others
go on. One line of progress per finished run. The seed data of every env is made once, before the
runs start (so parallel runs never record it twice).
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from typing import Any

__all__ = ["main", "run_benchmark"]


def _run_remote(spec: dict[str, Any]) -> dict[str, Any]:
    from sb3_raif.zoo.runner import run

    return run(**spec)


def _overrides(hyperparams: dict[str, dict[str, Any]], algo: str) -> dict[str, Any]:
    """The ``-params`` of one algorithm: those for every algorithm (``"*"``), then its own on top."""
    return {**hyperparams.get("*", {}), **hyperparams.get(algo, {})}


def _specs(
    algos, envs, seeds, steps, out, hyperparams, checkpoint_freq, command, tensorboard_log
) -> list[dict[str, Any]]:
    return [
        dict(
            algo=algo,
            env_id=env_id,
            seed=seed,
            steps=steps,
            log_folder=os.path.abspath(out),
            hyperparams=_overrides(hyperparams, algo),
            checkpoint_freq=checkpoint_freq,
            command=command,
            tensorboard_log=None if tensorboard_log is None else os.path.abspath(tensorboard_log),
        )
        for env_id in envs
        for algo in algos
        for seed in range(seeds)
    ]


def _prepare_seed_data(algos: list[str], envs: list[str], hyperparams: dict) -> None:
    """Make the seed data the runs' hyperparameters name, once per dataset, before the runs start."""
    from sb3_raif.experts.seed_data import ensure_seed_data
    from sb3_raif.zoo import hyperparams_block, hyperparams_file

    for algo in algos:
        for env_id in envs:
            block = {**hyperparams_block(hyperparams_file(algo), env_id), **_overrides(hyperparams, algo)}
            dataset = block.get("expert_data")
            if dataset:
                ensure_seed_data(env_id, dataset, progress=False)


def run_benchmark(
    algos: list[str],
    envs: list[str],
    seeds: int,
    steps: int,
    out: str,
    address: str | None = None,
    cpus_per_run: float = 1.0,
    gpus_per_run: float = 0.0,
    hyperparams: dict[str, dict[str, Any]] | None = None,
    checkpoint_freq: int = 5000,
    log=print,
    command: str | None = None,
    tensorboard_log: str | None = None,
) -> list[dict[str, Any]]:
    """Run every (algo, env, seed) as a Ray task; return one result per run (``done.json`` or error).

    :param hyperparams: overrides per algorithm (``{"raif": {...}}``; key ``"*"`` for every algorithm)
    :param command: recorded as every run's ``command.txt`` (``main`` passes its command line)
    :param tensorboard_log: TensorBoard root; each run's scalars in ``<root>/<algo>/<env name>_<seed>/``
    :return: per run ``{"algo", "env_id", "seed", "status": "done"|"skipped"|"failed", ...}``
    """
    import ray

    from sb3_raif.zoo.runner import DONE_FILE, check_carry_on, finished_run, run_dir

    hyperparams = hyperparams or {}
    specs = _specs(algos, envs, seeds, steps, out, hyperparams, checkpoint_freq, command, tensorboard_log)
    results: list[dict[str, Any]] = []
    pending_specs = []
    for spec in specs:
        folder = run_dir(spec["log_folder"], spec["algo"], spec["env_id"], spec["seed"])
        if finished_run(folder, spec["steps"]) is not None:
            results.append({**_key(spec), "status": "skipped"})
            log(f"[{len(results)}/{len(specs)}] skipped {_name(spec)}: finished before ({folder})")
            continue
        if (folder / DONE_FILE).exists():
            check_carry_on(folder, spec["steps"])  # before any run starts: a clear error, not a failed task
        pending_specs.append(spec)
    if not pending_specs:
        return results
    _prepare_seed_data(algos, envs, hyperparams)
    # A loaded machine (the 2-core CPU with runs on it) can take longer than Ray's 30 s to start its
    # raylet; and no usage-stats reporting from inside a benchmark.
    os.environ.setdefault("RAY_raylet_start_wait_time_s", "120")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
        else:
            ray.init(ignore_reinit_error=True, log_to_driver=False, include_dashboard=False)
    try:
        remote = ray.remote(_run_remote).options(
            num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=1, retry_exceptions=True
        )
        futures = {remote.remote(spec): spec for spec in pending_specs}
        while futures:
            ready, _ = ray.wait(list(futures), num_returns=1)
            spec = futures.pop(ready[0])
            try:
                done = ray.get(ready[0])
                results.append({**_key(spec), "status": "done", **done})
                log(f"[{len(results)}/{len(specs)}] done {_name(spec)}: {_done_line(done)}")
            except Exception as error:  # a run that failed twice: report it, the others go on
                results.append(
                    {**_key(spec), "status": "failed", "error": f"{type(error).__name__}: {error}"}
                )
                log(f"[{len(results)}/{len(specs)}] FAILED {_name(spec)} (after one retry): {error}")
    finally:
        if started:
            ray.shutdown()
    return results


def _done_line(done: dict[str, Any]) -> str:
    # The run's own training time (done.json), not the task's time since submission, which on a
    # machine that runs one task at a time includes the wait for the runs before it.
    line = f"{done['num_timesteps']} steps, {done['wall_time_s']:.0f} s of training"
    if done.get("extended_from"):
        line += f" (carried on from {done['extended_from']})"
    elif done.get("resumed_from"):
        total = done.get("wall_time_total_s")
        line += f" (resumed at {done['resumed_from']}" + (f"; {total:.0f} s in all)" if total else ")")
    return line


def _key(spec: dict[str, Any]) -> dict[str, Any]:
    return {k: spec[k] for k in ("algo", "env_id", "seed")}


def _name(spec: dict[str, Any]) -> str:
    return f"{spec['algo']} {spec['env_id']} seed {spec['seed']}"


def _parse_hyperparams(items: list[str] | None, algos: list[str]) -> dict[str, dict[str, Any]]:
    """``-params [algo.]key:value ...`` (rl-zoo3's syntax, evaluated the same way) per algorithm.

    :raises ValueError: an item that is not ``[algo.]key:value`` with a Python value, or whose
        ``algo.`` prefix is not among ``algos`` (it would apply to no run)
    """
    out: dict[str, dict[str, Any]] = {}
    for item in items or []:
        key, sep, value = item.partition(":")
        algo, _, name = key.rpartition(".")
        if not sep or not name.isidentifier() or not value.strip():
            raise ValueError(f"-params {item!r}: expected [algo.]key:value, e.g. raif.batch_size:8")
        if algo and algo not in algos:
            raise ValueError(f"-params {item!r}: {algo!r} is not among --algos {','.join(algos)}")
        try:
            out.setdefault(algo or "*", {})[name] = eval(value)  # rl-zoo3 evaluates them so too
        except Exception as error:  # any error of the user's expression, named with its item
            raise ValueError(
                f"-params {item!r}: the value {value!r} is not a Python expression that evaluates "
                f"({type(error).__name__}: {error}); quote a string: {name}:\"'...'\""
            ) from None
    return out


def _check_runs(algos: list[str], envs: list[str], seeds: int) -> None:
    """What every run needs, checked before Ray starts: each env registered, each (algo, env) a
    block in the algorithm's hyperparameter file, at least one seed.

    :raises ValueError: naming the env id or the missing block and what there is instead
    :raises FileNotFoundError: an algorithm without a hyperparameter file
    """
    import gymnasium as gym

    from sb3_raif.envs import close_env_ids
    from sb3_raif.hyperparams import hyperparams_blocks, hyperparams_file

    if not algos or not envs:
        raise ValueError("--algos and --envs each need at least one name")
    if seeds < 1:
        raise ValueError(f"--seeds must be >= 1 (seeds 0 .. N-1), got {seeds}")
    for env_id in envs:
        if env_id not in gym.registry:
            close = close_env_ids(env_id)
            hint = (
                f"; did you mean {', '.join(close)}?"
                if close
                else " (this package's ids start with sb3_raif/)"
            )
            raise ValueError(f"unknown env id {env_id!r}{hint}")
    for algo in algos:
        path = hyperparams_file(algo)
        blocks = hyperparams_blocks(path)
        for env_id in envs:
            if env_id not in blocks:
                raise ValueError(
                    f"{path.name} has no block for {env_id} (rl-zoo3 needs one per env): it has "
                    f"{', '.join(sorted(map(str, blocks)))}"
                )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_raif.benchmark", description=__doc__.split("\n")[0])
    parser.add_argument("--algos", required=True, help="comma-separated: raif,dreamer,ppo,sac,...")
    parser.add_argument("--envs", required=True, help="comma-separated env ids")
    parser.add_argument("--seeds", type=int, default=1, help="seeds 0 .. N-1 per (algo, env)")
    parser.add_argument("--steps", type=int, required=True, help="env steps per run")
    parser.add_argument("--out", required=True, help="rl-zoo3 log folder of the runs")
    parser.add_argument("--address", default=None, help="Ray cluster to join (default: start one here)")
    parser.add_argument("--cpus-per-run", type=float, default=1.0)
    parser.add_argument("--gpus-per-run", type=float, default=0.0)
    parser.add_argument("--checkpoint-freq", type=int, default=5000, help="env steps between checkpoints")
    parser.add_argument(
        "-tb", "--tensorboard-log", default=None,
        help="TensorBoard root (rl-zoo3's -tb); each run logs to <root>/<algo>/<env name>_<seed>/",
    )  # fmt: skip
    parser.add_argument(
        "-params", "--hyperparams", nargs="+", default=None,
        help="overrides, rl-zoo3 syntax; prefix algo. for one algorithm: raif.preset:\"'debug'\" n_envs:1",
    )  # fmt: skip
    args = parser.parse_args(argv)
    command = shlex.join(["python", "-m", "sb3_raif.benchmark", *(sys.argv[1:] if argv is None else argv)])
    algos = [a for a in args.algos.split(",") if a]
    envs = [e for e in args.envs.split(",") if e]
    import sb3_raif  # noqa: F401

    try:
        _check_runs(algos, envs, args.seeds)  # each algorithm's hyperparameter file among its checks
        hyperparams = _parse_hyperparams(args.hyperparams, algos)
    except (FileNotFoundError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    try:
        results = run_benchmark(
            algos, envs, args.seeds, args.steps, args.out, args.address, args.cpus_per_run,
            args.gpus_per_run, hyperparams, args.checkpoint_freq, command=command,
            tensorboard_log=args.tensorboard_log,
        )  # fmt: skip
    except ValueError as error:  # a finished run that cannot go on to --steps
        print(f"error: {error}", file=sys.stderr)
        return 2
    failed = [r for r in results if r["status"] == "failed"]
    finished = len(results) - len(failed)
    print(f"{finished} of {len(results)} runs finished; report: python -m sb3_raif.report {args.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
