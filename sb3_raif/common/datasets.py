"""Read seed data (Minari datasets written by :mod:`sb3_raif.experts.collect`) into plain numpy episodes.

:func:`load_episodes` gives one dict per episode of ``L`` steps::

    {"observations": (L + 1, H, W, 3) uint8, or a dict of such arrays (one per camera),
     "actions": (L, A), "rewards": (L,), "terminations": (L,), "truncations": (L,),
     "is_expert": (L,) bool,    # action t came from the expert
     "is_success": (L,) bool,   # the observation after action t is a success
     "states": (L + 1, D)}      # info["state"], when the dataset has it

Images are exact when the dataset keeps the frames in ``infos["pixels"]`` (collection does by default;
Minari itself stores image observations as lossy JPEG).

and checks the dataset's spaces against the env's when they are given, with errors that name the
mismatch. A dataset is named by its Minari id (local storage: ``$MINARI_DATASETS_PATH``, else
``~/.minari/datasets``; an id without ``-vN`` means its latest local version) or by a path to the
dataset's directory (the one holding ``data/``, or ``data/`` itself).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = ["check_spaces", "episode_rows", "list_datasets", "load_episodes", "open_dataset"]


def list_datasets() -> list[str]:
    """The ids of the Minari datasets in local storage."""
    import minari

    return sorted(minari.list_local_datasets())


def _datasets_root() -> Path:
    from minari.storage.datasets_root_dir import get_dataset_path

    return get_dataset_path()


def open_dataset(dataset_id_or_path: str | os.PathLike):
    """Open a local Minari dataset by id or by path; returns a :class:`minari.MinariDataset`.

    :raises FileNotFoundError: no such dataset (the message lists the local ones)
    """
    import minari

    path = Path(dataset_id_or_path)
    if path.exists():
        for data in (path / "data", path):
            if (data / "metadata.json").exists():
                return minari.MinariDataset(data)
        raise FileNotFoundError(f"{path} is no Minari dataset directory (no data/metadata.json in it)")

    dataset_id = str(dataset_id_or_path)
    local = list_datasets()
    if dataset_id not in local:
        from minari.dataset.minari_dataset import DATASET_ID_RE, parse_dataset_id

        match = DATASET_ID_RE.fullmatch(dataset_id)
        versions = []
        if match and match.group("version") is None:
            versions = [(parse_dataset_id(d)[2], d) for d in local if d.rsplit("-v", 1)[0] == dataset_id]
        if not versions:
            listing = ", ".join(local) if local else "none"
            raise FileNotFoundError(
                f"no Minari dataset {dataset_id!r} in local storage {_datasets_root()} "
                f"($MINARI_DATASETS_PATH); local datasets: {listing}. Record one with "
                f"`python -m sb3_raif.experts collect --env ... --expert ... --dataset-id {dataset_id}`"
            )
        dataset_id = max(versions)[1]
    return minari.load_dataset(dataset_id)


def _shape_dtype(space: spaces.Space) -> str:
    if isinstance(space, spaces.Box):
        return f"shape {space.shape} {space.dtype}"
    return repr(space)


def _check_observation(dataset: spaces.Space, env: spaces.Space, where: str) -> None:
    if isinstance(env, spaces.Dict) or isinstance(dataset, spaces.Dict):
        if not (isinstance(env, spaces.Dict) and isinstance(dataset, spaces.Dict)):
            raise ValueError(f"dataset {where} is {_describe(dataset)}, env expects {_describe(env)}")
        missing = sorted(set(env.spaces) - set(dataset.spaces))
        extra = sorted(set(dataset.spaces) - set(env.spaces))
        if missing or extra:
            raise ValueError(
                f"dataset {where} keys {sorted(dataset.spaces)} differ from the env's {sorted(env.spaces)}"
                + (f": missing {missing}" if missing else "")
                + (f", extra {extra}" if extra else "")
            )
        for key in env.spaces:
            _check_observation(dataset.spaces[key], env.spaces[key], f"observation key {key!r}")
        return
    if type(dataset) is not type(env):
        raise ValueError(f"dataset {where} is {_describe(dataset)}, env expects {_describe(env)}")
    if isinstance(env, spaces.Box):
        if dataset.shape != env.shape:
            raise ValueError(f"dataset {where} has shape {dataset.shape}, env expects {env.shape}")
        if dataset.dtype != env.dtype:
            raise ValueError(f"dataset {where} has dtype {dataset.dtype}, env expects {env.dtype}")
    elif dataset != env:
        raise ValueError(f"dataset {where} is {dataset}, env expects {env}")


def _describe(space: spaces.Space) -> str:
    if isinstance(space, spaces.Dict):
        return f"a Dict with keys {sorted(space.spaces)}"
    if isinstance(space, spaces.Box):
        return f"a Box of {_shape_dtype(space)}"
    return repr(space)


def check_spaces(
    dataset_observation_space: spaces.Space,
    dataset_action_space: spaces.Space,
    observation_space: spaces.Space | None = None,
    action_space: spaces.Space | None = None,
) -> None:
    """Raise a ValueError naming the first mismatch between the dataset's spaces and the env's.

    Observations: type, Dict keys, shape and dtype of each entry. Actions: shape, dtype and bounds.
    """
    if observation_space is not None:
        where = "observation"
        _check_observation(dataset_observation_space, observation_space, where)
    if action_space is not None:
        data, env = dataset_action_space, action_space
        if type(data) is not type(env):
            raise ValueError(f"dataset action space is {_describe(data)}, env expects {_describe(env)}")
        if isinstance(env, spaces.Box) and isinstance(data, spaces.Box):
            if data.shape != env.shape:
                raise ValueError(f"dataset actions have shape {data.shape}, env expects {env.shape}")
            if data.dtype != env.dtype:
                raise ValueError(f"dataset actions have dtype {data.dtype}, env expects {env.dtype}")
            if not (np.allclose(data.low, env.low) and np.allclose(data.high, env.high)):
                raise ValueError(
                    f"dataset action bounds [{data.low}, {data.high}] differ from the env's "
                    f"[{env.low}, {env.high}]"
                )
        elif data != env:
            raise ValueError(f"dataset action space {data} differs from the env's {env}")


def _flag(
    infos: dict | None, key: str, length: int, default: bool, fallback: str | None = None
) -> np.ndarray:
    """Per-step flag ``(L,)`` from the ``L + 1`` info entries (entry ``t + 1`` belongs to action ``t``)."""
    if infos:
        for name in (key, fallback):
            if name and name in infos:
                values = np.asarray(infos[name]).reshape(-1)
                if values.shape[0] != length + 1:
                    raise ValueError(
                        f"dataset infos[{name!r}] has {values.shape[0]} entries, expected {length + 1}"
                    )
                return values[1:].astype(bool) if name == key else values[1:] > 0.5
    warnings.warn(
        f"the dataset has no infos[{key!r}] (not recorded by sb3_raif.experts.collect?): "
        f"taking {key} = {default} for every step",
        stacklevel=3,
    )
    return np.full(length, default, dtype=bool)


def _to_numpy(obs: Any) -> Any:
    if isinstance(obs, dict):
        return {key: _to_numpy(value) for key, value in obs.items()}
    return np.asarray(obs)


def _observations(ep, space: spaces.Space, infos: dict | None) -> Any:
    """The episode's observations; images from the exact copy in ``infos["pixels"]`` when there is one.

    Minari stores image observations as JPEG (lossy); :mod:`sb3_raif.experts.collect` keeps the exact
    frames, flattened, in ``infos["pixels"]``.
    """
    obs = _to_numpy(ep.observations)
    pixels = infos.get("pixels") if infos else None
    if pixels is None:
        return obs
    n = len(ep.actions) + 1
    if isinstance(space, spaces.Dict):
        for key, flat in pixels.items():
            obs[key] = np.asarray(flat, dtype=np.uint8).reshape((n, *_shape(space[key])))
        return obs
    return np.asarray(pixels, dtype=np.uint8).reshape((n, *_shape(space)))


def _shape(space: spaces.Space) -> tuple[int, ...]:
    assert space.shape is not None, f"{space} has no shape"
    return space.shape


def load_episodes(
    dataset_id_or_path: str | os.PathLike,
    observation_space: spaces.Space | None = None,
    action_space: spaces.Space | None = None,
) -> list[dict[str, Any]]:
    """Read a Minari dataset into a list of episodes in plain numpy (see the module docstring).

    :param dataset_id_or_path: a local Minari dataset id (``-vN`` optional: the latest) or a dataset path
    :param observation_space: the env's observation space; a mismatch with the dataset's is a ValueError
    :param action_space: the env's action space; a mismatch (shape, dtype, bounds) is a ValueError
    :raises FileNotFoundError: no such dataset (the message lists the local ones)
    """
    dataset = open_dataset(dataset_id_or_path)
    check_spaces(dataset.observation_space, dataset.action_space, observation_space, action_space)
    episodes = []
    for ep in dataset.iterate_episodes():
        length = len(ep.actions)
        infos = ep.infos if isinstance(ep.infos, dict) else None
        episode = {
            "observations": _observations(ep, dataset.observation_space, infos),
            "actions": np.asarray(ep.actions),
            "rewards": np.asarray(ep.rewards, dtype=np.float64).reshape(length),
            "terminations": np.asarray(ep.terminations, dtype=bool).reshape(length),
            "truncations": np.asarray(ep.truncations, dtype=bool).reshape(length),
            "is_expert": _flag(infos, "is_expert", length, default=True),
            "is_success": _flag(infos, "is_success", length, default=False, fallback="success"),
        }
        if infos and "state" in infos:
            episode["states"] = np.asarray(infos["state"])
        episodes.append(episode)
    return episodes


def _to_layout(images: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """HWC frames ``(N, H, W, C)`` as the buffer stores them: CHW when its space is ``(C, H, W)``."""
    if images.ndim == 4 and images.shape[1:] != tuple(shape):
        return np.ascontiguousarray(images.transpose(0, 3, 1, 2))
    return images


def episode_rows(
    episode: dict[str, Any], observation_space: spaces.Space, action_space: spaces.Box
) -> dict[str, Any]:
    """A dataset episode (``L`` steps, ``L + 1`` observations) in the replay buffer's row format.

    The one place that reshapes seed data into rows (DreamerV3's row format, as
    :meth:`~sb3_raif.common.buffers.SequenceReplayBuffer.add_episode` takes it): row ``t`` holds
    observation ``o_t``, the action that led to it (zero on row 0, the others scaled from
    ``action_space``'s bounds to ``[-1, 1]`` as SB3 scales actions), the reward received on arriving,
    ``is_terminal`` on the last row of a terminated episode, ``is_expert`` on the row where the
    action was taken and ``is_success`` on the row the step reached.

    :param episode: one episode of :func:`load_episodes`
    :param observation_space: the buffer's observation space (images are transposed to CHW when it
        is, as SB3's ``VecTransposeImage`` gives them)
    :param action_space: the env's Box action space
    """
    length = len(episode["actions"])
    obs = episode["observations"]
    if isinstance(obs, dict):
        assert isinstance(observation_space, spaces.Dict)
        obs = {k: _to_layout(v, _shape(observation_space[k])) for k, v in obs.items()}
    else:
        obs = _to_layout(obs, _shape(observation_space))
    actions = np.asarray(episode["actions"], dtype=np.float32).reshape(length, -1)
    low, high = action_space.low, action_space.high
    scaled = np.clip(2.0 * ((actions - low) / (high - low)) - 1.0, -1.0, 1.0)
    terminal = np.zeros(length + 1, bool)
    terminal[-1] = bool(episode["terminations"][-1]) if length else False
    return {
        "obs": obs,
        "action": np.concatenate([np.zeros((1, scaled.shape[1]), np.float32), scaled]),
        "reward": np.concatenate([[0.0], np.asarray(episode["rewards"], np.float32)]),
        "is_terminal": terminal,
        "is_expert": np.append(np.asarray(episode["is_expert"], np.float32), 0.0),
        "is_success": np.concatenate([[0.0], np.asarray(episode["is_success"], np.float32)]),
    }
