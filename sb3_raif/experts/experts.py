"""The experts: where they live, how they load (SB3 models, Meta-World's scripted policies, the
mountain-car heuristic), and which env a state expert acts on. See :mod:`sb3_raif.experts`."""

from __future__ import annotations

import json
import os
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import sb3_raif.envs  # noqa: F401  (registers the sb3_raif/... ids)
from sb3_raif.envs.suites import suite_of, task_of

__all__ = [
    "BUILTIN_EXPERTS",
    "EXPERTS_ENV_VAR",
    "INFO_FILE",
    "MODEL_FILE",
    "RANDOM_EXPERT",
    "VECNORMALIZE_FILE",
    "Expert",
    "env_dir_name",
    "expert_dir",
    "experts_root",
    "load_expert",
    "metaworld_task",
    "mountain_car_heuristic",
    "random_expert",
    "read_expert_info",
    "state_env_id",
]

EXPERTS_ENV_VAR = "SB3_RAIF_EXPERTS"
MODEL_FILE = "model.zip"
VECNORMALIZE_FILE = "vecnormalize.pkl"
INFO_FILE = "expert.json"
#: Experts that need no training: which suites they serve.
BUILTIN_EXPERTS = {"scripted": ("metaworld", "fetch", "robosuite"), "heuristic": ("mountain_car",)}
#: The uniformly random policy of any env: the chance level (``evaluate --expert random``), no expert.
RANDOM_EXPERT = "random"


# -- names and places ------------------------------------------------------------------------------


def experts_root() -> Path:
    """The experts directory: ``$SB3_RAIF_EXPERTS``, else ``experts`` in the working directory."""
    return Path(os.environ.get(EXPERTS_ENV_VAR) or "experts")


def env_dir_name(env_id: str) -> str:
    """Folder name of an env id: ``sb3_raif/PixelMountainCar-State-v0`` -> ``PixelMountainCar-State-v0``."""
    name = env_id.split("/", 1)[1] if env_id.startswith("sb3_raif/") else env_id
    return name.replace("/", "-")


def expert_dir(env_id: str, algo: str, root: str | os.PathLike | None = None) -> Path:
    """Where the ``algo`` expert of an env lives: ``<root>/<state twin name>/<algo>/``."""
    return Path(root if root is not None else experts_root()) / env_dir_name(state_env_id(env_id)) / algo


def state_env_id(env_id: str) -> str:
    """The state twin of a pixel ``sb3_raif`` env id (a state id or a foreign Box env id is returned as is).

    :raises ValueError: the id is not registered (the message lists the ``sb3_raif`` state ids)
    """
    if env_id not in gym.registry:
        from sb3_raif.envs import close_env_ids, state_env_ids

        close = close_env_ids(env_id)
        hint = f"did you mean {', '.join(close)}? " if close else ""
        raise ValueError(
            f"unknown environment id {env_id!r}; {hint}the sb3_raif state twins are: "
            f"{', '.join(state_env_ids())} (pixel ids such as sb3_raif/PixelMountainCar-v0 map to their twin)"
        )
    if env_id.startswith("sb3_raif/") and not env_id.endswith("-State-v0"):
        base, _, version = env_id.rpartition("-")
        twin = f"{base}-State-{version}"
        if twin in gym.registry:
            return twin
    return env_id


def metaworld_task(env_id: str) -> str:
    """The Meta-World task of an ``sb3_raif/MetaWorld-<task>[-State]-v0`` id."""
    suite = suite_of(env_id)
    if suite is None or suite.key != "metaworld":
        raise ValueError(f"{env_id!r} is not an sb3_raif Meta-World env id (sb3_raif/MetaWorld-<task>-v0)")
    task = task_of(env_id)
    assert task is not None
    return task


def read_expert_info(path: str | os.PathLike) -> dict[str, Any]:
    """The ``expert.json`` of an expert directory (or of the directory holding a model file)."""
    path = Path(path)
    info_path = path / INFO_FILE if path.is_dir() else path.with_name(INFO_FILE)
    if not info_path.exists():
        raise FileNotFoundError(f"no {INFO_FILE} at {info_path}")
    return json.loads(info_path.read_text())


# -- built-in experts ------------------------------------------------------------------------------


def mountain_car_heuristic(state: np.ndarray) -> np.ndarray:
    """Energy pumping for mountain car: full throttle along the velocity (right when at rest).

    Solves every start of ``sb3_raif/PixelMountainCar-v0`` in about 53 agent steps (of 100).

    :param state: ``[position, velocity]``
    :return: action of shape ``(1,)``, float32
    """
    velocity = float(np.asarray(state).reshape(-1)[1])
    return np.array([1.0 if velocity >= 0.0 else -1.0], dtype=np.float32)


# -- the expert callable ---------------------------------------------------------------------------


class Expert:
    """A state -> action expert: ``expert(state)`` for one state, ``predict`` for SB3-style batches.

    Actions are clipped to ``action_space`` and returned as float32, so what is recorded is what the env
    applies. ``predict`` follows SB3's ``PolicyPredictor`` protocol, so
    ``stable_baselines3.common.evaluation.evaluate_policy`` can evaluate any expert.

    :param act: ``state (1-D) -> action``
    :param action_space: the state twin's action space (Box)
    :param name: a short description (``"ppo"``, ``"scripted"``, ...)
    :param act_batch: optional ``states (N, D) -> actions (N, A)`` (an SB3 model predicts batches at once)
    :param observation_shape: the state shape the expert expects (checked on every call when set)
    :param info: the expert's ``expert.json`` contents, when it has one
    """

    def __init__(
        self,
        act: Callable[[np.ndarray], np.ndarray],
        action_space: gym.spaces.Box,
        name: str,
        act_batch: Callable[[np.ndarray], np.ndarray] | None = None,
        observation_shape: tuple[int, ...] | None = None,
        info: dict[str, Any] | None = None,
    ):
        self._act = act
        self._act_batch = act_batch
        self.action_space = action_space
        self.name = name
        self.observation_shape = None if observation_shape is None else tuple(observation_shape)
        self.info = info or {}

    def _check(self, state: np.ndarray, batched: bool) -> None:
        if self.observation_shape is None:
            return
        shape = state.shape[1:] if batched else state.shape
        if shape != self.observation_shape:
            raise ValueError(
                f"expert {self.name!r} expects states of shape {self.observation_shape}, got {shape}: is it "
                f"the expert of this env (trained on {self.info.get('env_id', 'an unknown env')})?"
            )

    def _clip(self, action: np.ndarray) -> np.ndarray:
        action = np.asarray(action, dtype=np.float32)
        return np.clip(action, self.action_space.low, self.action_space.high).astype(np.float32)

    def __call__(self, state: np.ndarray) -> np.ndarray:
        state = np.asarray(state)
        self._check(state, batched=False)
        if self._act_batch is not None:
            return self._clip(np.asarray(self._act_batch(state[None]))[0])
        return self._clip(np.asarray(self._act(state)).reshape(self.action_space.shape))

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """SB3's ``predict`` for a batch of states ``(N, D)``: returns ``(actions (N, A), None)``."""
        observation = np.asarray(observation)
        self._check(observation, batched=True)
        if self._act_batch is not None:
            return self._clip(self._act_batch(observation)), None
        return np.stack([self(row) for row in observation]), None

    def __repr__(self) -> str:
        return f"Expert({self.name!r})"


def _sb3_algo_class(algo: str):
    try:
        from rl_zoo3.utils import ALGOS
    except ImportError:  # rl-zoo3 is optional for loading: SB3's own algorithms
        from stable_baselines3 import A2C, DDPG, DQN, PPO, SAC, TD3

        ALGOS = {"a2c": A2C, "ddpg": DDPG, "dqn": DQN, "ppo": PPO, "sac": SAC, "td3": TD3}
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; known: {', '.join(sorted(ALGOS))}")
    return ALGOS[algo]


def _is_algo_name(name: str) -> bool:
    try:
        _sb3_algo_class(name)
    except ValueError:
        return False
    return True


def random_expert(env_id: str, seed: int = 0) -> Expert:
    """Uniformly random actions in the action space of ``env_id``'s state twin, whatever the state.

    The chance level of a task (what ``python -m sb3_raif.experts evaluate --expert random`` measures),
    against which a trained agent's success rate is read; it is no expert, so seed data is never
    recorded with it (:func:`~sb3_raif.experts.collect_dataset` has ``epsilon`` for random actions).

    :param env_id: a pixel id or its state twin
    :param seed: seed of the action draws
    """
    env = gym.make(state_env_id(env_id))
    space = env.action_space
    env.close()
    if not isinstance(space, gym.spaces.Box):
        raise ValueError(f"the random expert needs a Box action space, {env_id!r} has {space}")
    space.seed(seed)
    return Expert(lambda _state: space.sample(), space, RANDOM_EXPERT)


def _builtin_expert(kind: str, env_id: str) -> Expert:
    suite = suite_of(env_id)
    if suite is None or suite.key not in BUILTIN_EXPERTS[kind]:
        raise ValueError(
            f"the {kind!r} expert exists for the {', '.join(BUILTIN_EXPERTS[kind])} suites only, "
            f"not for {env_id!r}"
        )
    if kind == "heuristic":
        space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        return Expert(mountain_car_heuristic, space, "heuristic", observation_shape=(2,))
    if suite.key == "robosuite":
        from sb3_raif.envs.robosuite import STATE_SHAPES
        from sb3_raif.envs.robosuite import scripted_policy as robosuite_policy

        task = task_of(env_id)
        assert task is not None
        space = gym.spaces.Box(-1.0, 1.0, (7,), np.float32)
        return Expert(robosuite_policy(task), space, "scripted", observation_shape=STATE_SHAPES[task])
    if suite.key == "fetch":
        from sb3_raif.envs.fetch import scripted_policy as fetch_policy

        task = task_of(env_id)
        assert task is not None
        shape = {"Reach": (16,), "Push": (31,)}[task]
        space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        return Expert(fetch_policy(task), space, "scripted", observation_shape=shape)
    from sb3_raif.envs.metaworld import scripted_policy

    policy = scripted_policy(metaworld_task(env_id))
    space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    return Expert(
        lambda s: policy.get_action(np.asarray(s, dtype=np.float64)),
        space,
        "scripted",
        observation_shape=(39,),
    )


def _model_file(path: Path) -> Path:
    if path.is_file():
        return path
    model = path / MODEL_FILE
    if model.exists():
        return model
    zips = sorted(path.glob("*.zip"))
    if len(zips) == 1:
        return zips[0]
    raise FileNotFoundError(f"no {MODEL_FILE} in {path}" + (f" (several .zip files: {zips})" if zips else ""))


def _load_model_expert(path: Path, env_id: str) -> Expert:
    folder = path if path.is_dir() else path.parent
    info: dict[str, Any] = {}
    if (folder / INFO_FILE).exists():
        info = read_expert_info(folder)
        if info.get("algo") in BUILTIN_EXPERTS:
            return _builtin_expert(info["algo"], env_id)
    model_path = _model_file(path)
    algo = info.get("algo") or folder.name.lower()
    try:
        cls = _sb3_algo_class(algo)
    except ValueError:
        raise ValueError(
            f"cannot tell which SB3 algorithm saved {model_path}: no {INFO_FILE} with an 'algo' and the "
            f"folder name {folder.name!r} is no algorithm name"
        ) from None
    twin = state_env_id(env_id)
    if info.get("env_id") and info["env_id"] != twin:
        raise ValueError(f"expert {folder} was trained on {info['env_id']}, not on {twin}")
    model = cls.load(model_path, device="cpu")
    normalize = None
    vec_path = folder / VECNORMALIZE_FILE
    if vec_path.exists():
        # VecNormalize.load() would also need a VecEnv to attach; only the statistics are needed here.
        with open(vec_path, "rb") as f:
            normalize = pickle.load(f)
        normalize.training = False

    def act_batch(states: np.ndarray) -> np.ndarray:
        states = np.asarray(states, dtype=np.float32)
        if normalize is not None:
            states = normalize.normalize_obs(states)
        return model.predict(states, deterministic=True)[0]

    return Expert(
        lambda s: act_batch(np.asarray(s)[None])[0],
        model.action_space,
        algo,
        act_batch=act_batch,
        observation_shape=model.observation_space.shape,
        info=info,
    )


def load_expert(path_or_name: str | os.PathLike, env_id: str) -> Expert:
    """Load an expert for ``env_id`` (a pixel id or its state twin) as a callable ``state -> action``.

    :param path_or_name: ``"scripted"`` (Meta-World), ``"heuristic"`` (mountain car), ``"random"`` (any
        env: :func:`random_expert`, the chance level), a path to an expert
        directory or to a model ``.zip``, or an algorithm name (``"ppo"``, ``"sac"``, ...) looked up in
        :func:`expert_dir` (``$SB3_RAIF_EXPERTS/<env>/<algo>/``)
    :param env_id: the env the expert will act in; its ``info["state"]`` is what the expert sees
    :raises FileNotFoundError: no such expert (the message says how to train one)
    :raises ValueError: the expert does not fit the env
    """
    state_env_id(env_id)  # validates the id
    name = str(path_or_name)
    if name in BUILTIN_EXPERTS:
        return _builtin_expert(name, env_id)
    if name == RANDOM_EXPERT:
        return random_expert(env_id)
    path = Path(name)
    if os.sep not in name and not name.endswith(".zip"):
        if _is_algo_name(name.lower()):  # the expert in the experts root
            folder = expert_dir(env_id, name.lower())
            if folder.exists():
                return _load_model_expert(folder, env_id)
            raise FileNotFoundError(
                f"no {name} expert for {state_env_id(env_id)} at {folder}; train one with "
                f"`python -m sb3_raif.experts train --env {state_env_id(env_id)} --algo {name.lower()}` "
                f"(the experts root is ${EXPERTS_ENV_VAR} or ./experts)"
            )
        if not path.exists():
            raise ValueError(
                f"unknown expert {name!r}: use 'scripted', 'heuristic', 'random', an algorithm name or a path"
            )
    if path.exists():
        return _load_model_expert(path, env_id)
    raise FileNotFoundError(f"no expert at {path}")
