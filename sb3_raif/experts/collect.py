"""Record an expert acting on ``info["state"]`` of a pixel env into a Minari dataset (seed imitation data).

Each step the expert sees the low-dimensional ``info["state"]`` (the observation of the state twin)
and its action is applied to the pixel env. The dataset holds the pixel observations (an image or a
Dict of camera images), actions, rewards, terminations and truncations, and these infos, one entry
per observation (``L + 1`` per episode, the first from ``reset``):

* ``infos["is_expert"]``: the action that led to this observation came from the expert (``False`` on
  the reset entry and for ``epsilon``-random actions)
* ``infos["is_success"]``: the env's success flag of this observation
* ``infos["state"]``: the low-dimensional state (float32)
* ``infos["pixels"]``: the exact frames, flattened (a dict of them for Dict observations; see below)

Why ``pixels``: Minari 0.5 stores every uint8 image observation as a JPEG (both its HDF5 and Arrow
formats), which is lossy: on these 64x64 frames a mean error of 3-5 intensity levels, more than 8 on
12-20 % of the pixels and up to about 170 on small coloured objects (chroma subsampling). The flat copy
is not taken for an image, so Minari keeps it exactly, and
:func:`sb3_raif.common.datasets.load_episodes` returns the exact frames from it. ``lossless=False``
leaves it out (the dataset is then about 10x smaller and its images are JPEG-decoded).

The episodes are written with Minari's own ``create_dataset_from_buffers`` and
``MinariDataset.update_dataset_from_buffer`` (one episode at a time, so memory stays bounded) into
Minari's local storage (``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``); nothing is uploaded.
Minari's ``DataCollector`` wrapper would do the same but needs jax (``minari[create]``) to append
steps. Collection runs whole episodes: it stops at the first episode end after ``steps`` agent steps.
"""

from __future__ import annotations

import os
import shutil
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_raif.envs.suites import suite_of
from sb3_raif.experts.experts import RANDOM_EXPERT, Expert, load_expert

__all__ = ["collect_dataset", "normalize_dataset_id"]


def normalize_dataset_id(dataset_id: str) -> str:
    """Check a Minari dataset id, adding ``-v0`` when it has no version (Minari requires one).

    :raises ValueError: the id is malformed (Minari's ``(namespace/)name-v(version)``)
    """
    from minari.dataset.minari_dataset import DATASET_ID_RE

    match = DATASET_ID_RE.fullmatch(dataset_id)
    if not match:
        raise ValueError(
            f"malformed Minari dataset id {dataset_id!r}: use (namespace/)name-v(version), "
            f"e.g. sb3_raif/mountain-car-expert-v0 (letters, digits, '-', '_')"
        )
    if match.group("version") is None:
        dataset_id = f"{dataset_id}-v0"
    return dataset_id


def _is_image(space: spaces.Space) -> bool:
    return isinstance(space, spaces.Box) and space.dtype == np.uint8 and len(space.shape) in (2, 3)


class _Episode:
    """One episode's lists, in the layout of Minari's ``EpisodeBuffer`` (dicts of lists for Dict spaces)."""

    def __init__(
        self, observation_space: spaces.Space, obs: Any, info: dict, seed: int | None, lossless: bool
    ):
        self.space = observation_space
        self.seed = seed
        self.lossless = lossless
        keys = list(observation_space.spaces) if isinstance(observation_space, spaces.Dict) else None
        self.keys = keys
        self.observations: Any = {k: [] for k in keys} if keys else []
        self.actions: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.terminations: list[bool] = []
        self.truncations: list[bool] = []
        self.infos: dict[str, Any] = {"is_expert": [], "is_success": [], "state": []}
        if lossless:
            spaces_by_key: Any = observation_space  # a Dict when there are keys
            self.infos["pixels"] = {k: [] for k in keys if _is_image(spaces_by_key[k])} if keys else []
        self._add_observation(obs, info, is_expert=False)

    def _add_observation(self, obs: Any, info: dict, is_expert: bool) -> None:
        if "state" not in info:
            raise KeyError(
                "the env gives no info['state']: collection needs an sb3_raif env (or one with SuccessInfo)"
            )
        if self.keys:
            for k in self.keys:
                self.observations[k].append(np.asarray(obs[k]))
                if self.lossless and k in self.infos["pixels"]:
                    self.infos["pixels"][k].append(np.asarray(obs[k]).reshape(-1))
        else:
            self.observations.append(np.asarray(obs))
            if self.lossless and _is_image(self.space):
                self.infos["pixels"].append(np.asarray(obs).reshape(-1))
        self.infos["is_expert"].append(np.bool_(is_expert))
        self.infos["is_success"].append(np.bool_(bool(info.get("is_success", False))))
        self.infos["state"].append(np.asarray(info["state"], dtype=np.float32))

    def step(self, action, obs, reward, terminated, truncated, info, is_expert: bool) -> None:
        self.actions.append(np.asarray(action))
        self.rewards.append(float(reward))
        self.terminations.append(bool(terminated))
        self.truncations.append(bool(truncated))
        self._add_observation(obs, info, is_expert)

    def buffer(self):
        from minari.data_collector.episode_buffer import EpisodeBuffer

        infos = dict(self.infos)
        if self.lossless and not infos["pixels"]:
            del infos["pixels"]  # no image observations
        return EpisodeBuffer(
            seed=self.seed,
            observations=self.observations,
            actions=self.actions,
            rewards=self.rewards,
            terminations=self.terminations,
            truncations=self.truncations,
            infos=infos,
        )


def collect_dataset(
    env_id: str,
    expert: Expert | str | os.PathLike,
    steps: int,
    dataset_id: str,
    seed: int = 0,
    *,
    epsilon: float = 0.0,
    lossless: bool = True,
    overwrite: bool = False,
    data_format: str | None = None,
    progress: bool = False,
    env_kwargs: dict[str, Any] | None = None,
    description: str | None = None,
):
    """Run an expert on ``info["state"]`` of ``env_id`` and store the episodes as a local Minari dataset.

    :param env_id: the pixel env to record (e.g. ``sb3_raif/PixelMountainCar-v0``)
    :param expert: an :class:`~sb3_raif.experts.Expert` or what :func:`~sb3_raif.experts.load_expert` takes
        (``"heuristic"``, ``"scripted"``, ``"ppo"``, a path)
    :param steps: agent steps to record at least; the last episode is finished
    :param dataset_id: Minari id, ``(namespace/)name-v(version)`` (``-v0`` added when missing)
    :param seed: seed of the first episode (episode ``k`` is reset with ``seed + k``) and of the noise
    :param epsilon: per-step probability of a uniformly random action instead of the expert's
        (flagged ``is_expert=False``)
    :param lossless: also keep the exact frames in ``infos["pixels"]`` (Minari JPEG-encodes images)
    :param overwrite: delete an existing local dataset with this id first (else it is an error)
    :param data_format: Minari storage format (``"hdf5"``, the default, or ``"arrow"``)
    :param progress: show a progress bar
    :param env_kwargs: extra ``gym.make`` keyword arguments
    :param description: dataset description (default: says which expert on which env)
    :return: the new :class:`minari.MinariDataset`
    """
    import minari
    from minari.storage.datasets_root_dir import get_dataset_path
    from tqdm.auto import tqdm

    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
    dataset_id = normalize_dataset_id(dataset_id)
    # The expert first: a missing one must not cost the dataset that overwrite would delete.
    if not isinstance(expert, Expert):
        expert = load_expert(expert, env_id)
    if expert.name == RANDOM_EXPERT:
        raise ValueError(
            "the random policy is a chance level, not an expert: its steps would be flagged is_expert and "
            "treated as preferred by the self-revision; record an expert with epsilon (--epsilon) instead"
        )
    if os.path.exists(get_dataset_path(dataset_id)):
        if not overwrite:
            raise ValueError(
                f"a local Minari dataset {dataset_id!r} exists already (at {get_dataset_path(dataset_id)}); "
                f"pass overwrite=True (--overwrite) or choose another id or version"
            )
        minari.delete_dataset(dataset_id)

    env = gym.make(env_id, **(env_kwargs or {}))
    env.action_space.seed(seed)
    rng = np.random.default_rng(seed)
    suite = suite_of(env_id)
    returns: list[float] = []
    successes: list[bool] = []
    n_steps = 0
    dataset = None
    try:
        with tqdm(total=steps, desc=f"collect {dataset_id}", disable=not progress, unit="step") as bar:
            obs, info = env.reset(seed=seed)
            episode = _Episode(env.observation_space, obs, info, seed, lossless)
            ep_return, ep_success = 0.0, False
            while True:
                is_expert = bool(rng.random() >= epsilon)
                action = expert(info["state"]) if is_expert else env.action_space.sample()
                obs, reward, terminated, truncated, info = env.step(action)
                episode.step(action, obs, reward, terminated, truncated, info, is_expert)
                n_steps += 1
                ep_return += float(reward)
                ep_success |= bool(info["is_success"])
                bar.update(1)
                if not (terminated or truncated):
                    continue
                returns.append(ep_return)
                successes.append(ep_success)
                bar.set_postfix(episodes=len(returns), success=f"{np.mean(successes):.2f}")
                if dataset is None:
                    with warnings.catch_warnings():
                        # Minari warns for each metadata field left empty (author e-mail, ...).
                        warnings.filterwarnings("ignore", message=".*is set to None.*")
                        dataset = minari.create_dataset_from_buffers(
                            dataset_id,
                            [episode.buffer()],
                            env=env,
                            eval_env=env_id,
                            algorithm_name=f"sb3_raif expert: {expert.name}",
                            author="sb3_raif",
                            code_permalink="sb3_raif.experts.collect",
                            description=description
                            or (
                                f"{expert.name} expert acting on info['state'] of {env_id}; "
                                f"infos: is_expert, is_success, state"
                                + (", pixels (exact frames)" if lossless else "")
                            ),
                            data_format=data_format,
                        )
                else:
                    dataset.update_dataset_from_buffer([episode.buffer()])
                if n_steps >= steps:
                    break
                obs, info = env.reset(seed=seed + len(returns))
                episode = _Episode(env.observation_space, obs, info, seed + len(returns), lossless)
                ep_return, ep_success = 0.0, False
    except BaseException:
        # No half-written dataset (the id did not exist when collection started).
        shutil.rmtree(get_dataset_path(dataset_id), ignore_errors=True)
        raise
    finally:
        env.close()

    metadata: dict[str, Any] = {
        "sb3_raif": {
            "env_id": env_id,
            "expert": expert.name,
            "expert_success_rate": float(np.mean(successes)),
            "mean_return": float(np.mean(returns)),
            "episodes": len(returns),
            "steps": n_steps,
            "epsilon": epsilon,
            "seed": seed,
            "lossless_pixels": lossless,
        }
    }
    if suite is not None:
        # For minari.get_normalized_score: the never-solved return and the expert's mean return.
        metadata.update(
            ref_min_score=suite.reward_floor,
            ref_max_score=float(np.mean(returns)),
            num_episodes_average_score=len(returns),
        )
    dataset.storage.update_metadata(metadata)
    return dataset
