"""Experts on the state MDPs and the seed imitation data they record (Algorithm 2 of the paper).

An *expert* acts on the low-dimensional state: the observation of a ``...-State-v0`` twin, which is
``info["state"]`` of the pixel env. Three kinds:

* an SB3 model trained with ``python -m sb3_raif.experts train`` (:mod:`sb3_raif.experts.train`),
  stored in ``<experts root>/<env name>/<algo>/`` as ``model.zip`` (+ ``vecnormalize.pkl``) and
  ``expert.json``;
* ``"scripted"``: Meta-World's own scripted policy for the task;
* ``"heuristic"``: an energy-pumping controller for mountain car (push along the velocity).

``"random"`` (:func:`random_expert`, uniform actions) is the chance level of any env for
``evaluate``; it is no expert and records no seed data.

:func:`load_expert` turns any of them into a callable ``state -> action``; collection
(:mod:`sb3_raif.experts.collect`) runs it on ``info["state"]`` while recording the pixel env into a
Minari dataset, which :func:`sb3_raif.common.datasets.load_episodes` reads back.

The experts root is ``$SB3_RAIF_EXPERTS`` when set, else ``./experts``.

Modules: :mod:`~sb3_raif.experts.experts` (loading, places), :mod:`~sb3_raif.experts.train`,
:mod:`~sb3_raif.experts.collect`, :mod:`~sb3_raif.experts.seed_data`; reading the datasets back is
:mod:`sb3_raif.common.datasets`. This package only re-exports.
"""

from sb3_raif.experts.experts import (
    BUILTIN_EXPERTS,
    EXPERTS_ENV_VAR,
    INFO_FILE,
    MODEL_FILE,
    RANDOM_EXPERT,
    VECNORMALIZE_FILE,
    Expert,
    env_dir_name,
    expert_dir,
    experts_root,
    load_expert,
    metaworld_task,
    mountain_car_heuristic,
    random_expert,
    read_expert_info,
    state_env_id,
)

__all__ = [
    "BUILTIN_EXPERTS",
    "EXPERTS_ENV_VAR",
    "INFO_FILE",
    "MODEL_FILE",
    "RANDOM_EXPERT",
    "VECNORMALIZE_FILE",
    "Expert",
    "collect_dataset",
    "env_dir_name",
    "expert_dir",
    "experts_root",
    "load_episodes",
    "load_expert",
    "metaworld_task",
    "mountain_car_heuristic",
    "random_expert",
    "read_expert_info",
    "state_env_id",
]


def __getattr__(name: str):
    # Lazy: collection needs minari, training rl-zoo3; loading an expert needs neither.
    if name == "collect_dataset":
        from sb3_raif.experts.collect import collect_dataset

        return collect_dataset
    if name == "load_episodes":
        from sb3_raif.common.datasets import load_episodes

        return load_episodes
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
