"""One resumable rl-zoo3 training run: what every trial of ``python -m sb3_raif.benchmark`` executes.

:func:`run` trains ``algo`` on ``env_id`` for ``steps`` env steps with rl-zoo3's
:class:`~rl_zoo3.exp_manager.ExperimentManager` (this package's hyperparameter files, rl-zoo3's
envs, Monitor logs and saving) in ``<log_folder>/<algo>/<env name>_<seed>/``, rl-zoo3's log layout.
It checkpoints every ``checkpoint_freq`` steps (:class:`~sb3_raif.common.checkpoints.KeepLastCheckpoints`,
the replay buffer included), and

* skips a run whose ``done.json`` exists with at least ``steps`` env steps (a finished run),
* carries a finished run on to a larger ``steps`` from the checkpoint it finished with (every run
  checkpoints its end): its ``done.json`` becomes ``done_<steps>_steps.json`` (its command is kept
  as ``command_<steps>_steps.txt``) and the new one says ``extended_from``, so the same sweep with
  a larger ``--steps`` extends every seed,
* resumes an interrupted run from its newest checkpoint: model, replay buffer and counters, then
  ``learn(steps - num_timesteps, reset_num_timesteps=False)``; the Monitor CSV is appended to,
  after the rows of the episodes that ended past the checkpoint are cut from it (those steps are
  trained again, and their episodes would otherwise count twice).

Each checkpoint also writes ``timing.json`` (the training wall time up to it, over all attempts),
so ``done.json`` has the run's total time when it was resumed (the work after the last checkpoint
of an interrupted attempt is redone and not counted). ``command`` replaces rl-zoo3's
``command.txt`` (its ``sys.argv``, which inside a Ray worker is the worker's).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import time
from pathlib import Path
from typing import Any

from sb3_raif.common.atomic import atomic_path, atomic_write_text

__all__ = [
    "DONE_FILE",
    "check_carry_on",
    "earlier_parts",
    "extended_from",
    "finished_run",
    "run",
    "run_dir",
    "trim_monitors",
]

#: Written into a run's folder when it has finished (its budget, wall time, checkpoint resumes).
DONE_FILE = "done.json"
#: The training wall time up to the newest checkpoint, over all attempts of the run.
TIMING_FILE = "timing.json"
CHECKPOINT_PREFIX = "rl_model"


def run_dir(log_folder: str | Path, algo: str, env_id: str, seed: int) -> Path:
    """``<log_folder>/<algo>/<env name>_<seed>``: rl-zoo3's layout with the seed as the run number."""
    from huggingface_sb3 import EnvironmentName

    return Path(log_folder) / algo / f"{EnvironmentName(env_id)}_{seed}"


def finished_run(folder: str | Path, steps: int) -> dict[str, Any] | None:
    """The ``done.json`` of the run in ``folder`` if it has trained at least ``steps`` env steps."""
    path = Path(folder) / DONE_FILE
    if not path.exists():
        return None
    done = json.loads(path.read_text())
    reached = done.get("num_timesteps", done.get("steps"))
    return done if reached is None or int(reached) >= steps else None  # None: made by hand, unknown


def earlier_parts(folder: str | Path) -> list[tuple[int, Path]]:
    """The ``done_<steps>_steps.json`` files a run carried on left, as ``(steps, path)``, oldest first."""
    found = [(int(m.group(1)), p) for p in Path(folder).glob("done_*_steps.json")
             if (m := re.fullmatch(r"done_(\d+)_steps\.json", p.name))]  # fmt: skip
    return sorted(found)


def extended_from(folder: str | Path) -> int | None:
    """The env steps a run had finished at before it was carried on (its newest
    ``done_<steps>_steps.json``), or None for a run never extended."""
    parts = earlier_parts(folder)
    return parts[-1][0] if parts else None


def check_carry_on(folder: str | Path, steps: int) -> int:
    """Raise ``ValueError`` unless the finished run in ``folder`` can go on to ``steps`` env steps:
    it needs the checkpoint of its end to go on from (with the replay buffer where it has one).
    Return the env steps it finished at."""
    from sb3_raif.common.checkpoints import latest_checkpoint

    finished = int(json.loads((Path(folder) / DONE_FILE).read_text())["num_timesteps"])
    checkpoint = latest_checkpoint(folder, CHECKPOINT_PREFIX, need_replay_buffer=False)
    if checkpoint is None or checkpoint.steps != finished:
        raise ValueError(
            f"{folder} finished at {finished:,} env steps and cannot go on to {steps:,}: it has no "
            f"checkpoint {CHECKPOINT_PREFIX}_{finished}_steps.zip (newest: "
            f"{checkpoint.model.name if checkpoint else 'none'}; runs made before checkpoints at "
            "the end have none). Ask for at most the steps it has, or train it again in a new folder."
        )
    return finished


def _carry_on(folder: Path, steps: int) -> None:
    """Set a finished run's ``done.json`` aside (as ``done_<steps>_steps.json``, and the commands of
    its ``command.txt`` files as ``command_<steps>_steps.txt`` beside them) to go on from its end."""
    finished = check_carry_on(folder, steps)
    for command in folder.glob("*/command.txt"):  # rl-zoo3's setup writes the new run's over it
        shutil.copyfile(command, command.with_name(f"command_{finished}_steps.txt"))
    os.replace(folder / DONE_FILE, folder / f"done_{finished}_steps.json")


def _monitor_keywords(folder: Path, env_id: str, resuming: bool) -> tuple[str, ...]:
    """The ``info`` keys Monitor records per episode: ``is_success``, and ``episode_success`` (any
    success step, :class:`~sb3_raif.envs.wrappers.EpisodeSuccess`) on the sb3_raif envs. A resumed run
    appends rows without a header, so it keeps the columns its CSVs were started with."""
    from sb3_raif.envs.suites import suite_of
    from sb3_raif.envs.wrappers import EpisodeSuccess

    keys = ("is_success", EpisodeSuccess.KEY)
    if resuming:
        for path in sorted(folder.glob("*monitor.csv")):
            with open(path) as handle:
                handle.readline()  # the JSON header
                columns = handle.readline().strip().split(",")
            return tuple(key for key in keys if key in columns)
    return keys if suite_of(env_id) is not None else keys[:1]


def trim_monitors(folder: str | Path, steps: int) -> int:
    """Cut from a run's Monitor CSVs (one per env) the episodes that ended after env step ``steps``
    of the run, counted over all envs; return how many rows were cut.

    The envs of a VecEnv step together, so with ``n`` CSVs env ``i``'s episodes that end by its own
    step ``steps // n`` are kept. The episode running at the checkpoint is in no CSV (a resumed run
    starts new episodes), so the Monitor's steps lag the run's by at most one episode per resume.
    """
    paths = sorted(Path(folder).glob("*monitor.csv"))
    cut = 0
    for path in paths:
        # bytes, so the rows kept keep their line endings (Monitor's csv writer ends rows with \r\n)
        lines = path.read_bytes().splitlines(keepends=True)
        if len(lines) < 2:  # not even the column names: nothing recorded
            continue
        header, rows = lines[:2], lines[2:]
        ended, keep = 0, 0
        length = header[1].decode().strip().split(",").index("l")
        for row in rows:
            ended += int(row.decode().split(",")[length])
            if ended > steps // len(paths):
                break
            keep += 1
        if keep < len(rows):
            with atomic_path(path) as tmp:
                tmp.write_bytes(b"".join(header + rows[:keep]))
            cut += len(rows) - keep
    return cut


def _namespace(
    algo: str, env_id: str, steps: int, seed: int, conf: str, hyperparams: dict
) -> argparse.Namespace:
    # What rl-zoo3's train() would record in args.yml (enjoy reads env_kwargs from it).
    return argparse.Namespace(
        algo=algo, env=env_id, n_timesteps=steps, seed=seed, conf_file=conf, hyperparams=hyperparams,
        env_kwargs=None, eval_env_kwargs=None, gym_packages=["sb3_raif"], trained_agent="", device="auto",
        vec_env="dummy", n_eval_envs=1, eval_freq=-1, eval_episodes=5, save_freq=-1, log_folder=None,
    )  # fmt: skip


def run(
    algo: str,
    env_id: str,
    seed: int,
    steps: int,
    log_folder: str | Path,
    hyperparams: dict[str, Any] | None = None,
    checkpoint_freq: int = 5000,
    conf_file: str | None = None,
    device: str = "auto",
    verbose: int = 0,
    command: str | None = None,
    tensorboard_log: str | Path | None = None,
) -> dict[str, Any]:
    """Train (or resume, or carry on, or skip) one run; return the contents of its ``done.json``.

    :param algo: ``raif``, ``dreamer`` or any rl-zoo3 algorithm (``ppo``, ``sac``, ...)
    :param env_id: a registered env id with a block in the algorithm's hyperparameter file
    :param seed: the run's seed (also its run number in the folder name)
    :param steps: env steps of the run (overrides the file's ``n_timesteps``)
    :param log_folder: rl-zoo3's ``-f`` folder
    :param hyperparams: overrides of the file's block (rl-zoo3's ``-params``)
    :param checkpoint_freq: env steps between checkpoints (the newest one is kept)
    :param conf_file: hyperparameter file (default: this package's ``<algo>.yml``)
    :param device: torch device
    :param verbose: rl-zoo3 verbosity
    :param command: the command line to record in the run's ``command.txt`` (default: rl-zoo3's,
        this process's ``sys.argv``)
    :param tensorboard_log: TensorBoard root (rl-zoo3's ``-tb``): the run's scalars go to
        ``<root>/<algo>/<env name>_<seed>/``, one folder per run as in ``log_folder``, and a resumed
        run goes on in the same event series
    """
    from rl_zoo3.exp_manager import ExperimentManager

    import sb3_raif  # noqa: F401  (env ids)
    from sb3_raif.common.checkpoints import KeepLastCheckpoints, latest_checkpoint
    from sb3_raif.common.provenance import compute_path, machine, versions
    from sb3_raif.zoo import hyperparams_file, register_algos

    register_algos()
    folder = run_dir(log_folder, algo, env_id, seed)
    done_before = finished_run(folder, steps)
    if done_before is not None:
        return done_before
    if (folder / DONE_FILE).exists():
        _carry_on(folder, steps)
    conf = str(conf_file or hyperparams_file(algo))
    overrides = dict(hyperparams or {})
    checkpoint = latest_checkpoint(folder, CHECKPOINT_PREFIX, need_replay_buffer=False)
    if checkpoint is not None:
        trim_monitors(folder, checkpoint.steps)
    # A resumed run appends to its Monitor CSV instead of starting a new one.
    overrides["monitor_kwargs"] = dict(
        info_keywords=_monitor_keywords(folder, env_id, resuming=checkpoint is not None),
        override_existing=checkpoint is None,
    )
    manager = ExperimentManager(
        _namespace(algo, env_id, steps, seed, conf, overrides),
        algo,
        env_id,
        str(log_folder),
        n_timesteps=steps,
        eval_freq=-1,
        hyperparams=overrides,
        trained_agent=str(checkpoint.model) if checkpoint is not None else "",
        seed=seed,
        verbose=verbose,
        device=device,
        config=conf,
    )
    manager.save_path = str(folder)  # the seed's folder, also when resuming
    manager.params_path = str(folder / str(manager.env_name))
    start = time.time()
    setup = manager.setup_experiment()
    assert setup is not None, "rl-zoo3 returns no model only when optimizing hyperparameters"
    model: Any = setup[0]
    if command is not None:
        atomic_write_text(Path(manager.params_path) / "command.txt", command + "\n")
    if tensorboard_log is not None:
        # Per run rather than rl-zoo3's <root>/<env name>/<ALGO>_<n>, whose numbering cannot tell
        # seeds apart and races between parallel runs. SB3 reads it when learn() starts.
        model.tensorboard_log = str(run_dir(tensorboard_log, algo, env_id, seed))
    if checkpoint is not None and checkpoint.replay_buffer is not None:
        model.load_replay_buffer(checkpoint.replay_buffer)
    has_buffer = hasattr(model, "save_replay_buffer") and getattr(model, "replay_buffer", None) is not None
    before = _time_before(folder, checkpoint.steps) if checkpoint is not None else 0.0

    def record_time(num_timesteps: int) -> None:
        if before is not None:
            seconds = round(before + time.time() - start, 1)
            atomic_write_text(
                folder / TIMING_FILE, json.dumps({"steps": num_timesteps, "wall_time_s": seconds})
            )

    saver = KeepLastCheckpoints(
        max(checkpoint_freq // manager.n_envs, 1),
        str(folder),
        name_prefix=CHECKPOINT_PREFIX,
        save_replay_buffer=has_buffer,
        keep_last=1,
        on_save=record_time,
        save_at_end=True,
    )
    remaining = steps - (model.num_timesteps if checkpoint is not None else 0)
    model.learn(remaining, callback=[*manager.callbacks, saver], reset_num_timesteps=checkpoint is None)
    manager.save_trained_model(model)
    model.env.close()
    this_attempt = time.time() - start
    done = {
        "algo": algo,
        "env_id": env_id,
        "seed": seed,
        "steps": steps,
        "num_timesteps": int(model.num_timesteps),
        "resumed_from": checkpoint.steps if checkpoint is not None else None,
        "extended_from": extended_from(folder),
        "wall_time_s": round(this_attempt, 1),  # of this attempt (the last, when resumed)
        # over all attempts up to the checkpoint resumed from, plus this one (None: not recorded)
        "wall_time_total_s": None if before is None else round(before + this_attempt, 1),
        "versions": versions(),
        "machine": machine(),
        "compute_path": compute_path(model),
    }
    atomic_write_text(folder / DONE_FILE, json.dumps(done, indent=1) + "\n")
    return done


def _time_before(folder: Path, checkpoint_steps: int) -> float | None:
    """The training wall time up to the checkpoint a run resumes from, if it was recorded."""
    path = folder / TIMING_FILE
    try:
        timing = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if timing.get("steps") != checkpoint_steps:
        return None  # interrupted between the checkpoint and its timing: unknown
    return float(timing["wall_time_s"])
