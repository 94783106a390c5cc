"""The facts of each environment suite, in one place: ids, lengths, rewards, metrics, experts, names.

Every other module asks this one: the gymnasium registration (:mod:`sb3_raif.envs.registration`),
the metrics (the relative-stability offsets), the experts and seed data (which expert, how many
steps, which dataset id), the reports (display names, the paper's budgets) and the zoo.

Adding a suite means one :class:`Suite` entry in :data:`SUITES` (and its env module).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "NAMESPACE",
    "SUITES",
    "Suite",
    "dataset_id",
    "pixel_env_ids",
    "state_env_ids",
    "suite_of",
    "task_of",
]

NAMESPACE = "sb3_raif"


@dataclass(frozen=True)
class Suite:
    """One suite of tasks (appendix G of the paper; Fetch is beyond it).

    :param key: short name used in files and tables (``"mountain_car"``, ``"metaworld"``, ...)
    :param display: name for people (tables, plots)
    :param prefix: the env name prefix: ``<prefix><task>-v0`` (``PixelMountainCar`` has no task)
    :param tasks: the registered tasks (empty: one env, no task part)
    :param entry_point: gymnasium entry point of the pixel env (its ``-State`` twin takes ``state=True``)
    :param max_steps: agent steps per episode (the time limit)
    :param reward_floor: the return of an episode that never succeeds (Minari's ``ref_min_score``)
    :param rs_offset: the per-step reward offset of relative stability (the authors' code), or None
    :param expert: the default expert that records seed data: ``"ppo"``/``"sac"`` (an SB3 model trained
        on the state twin), ``"scripted"`` (Meta-World's policies, Fetch's in ``envs/fetch.py``,
        robosuite's in ``envs/robosuite.py``) or None (no expert defined)
    :param seed_steps: expert steps recorded as seed data (about, whole episodes)
    :param paper_steps: env steps per run in the paper's Table 2, or None (not in the paper)
    :param task_experts: ``(task, expert)`` pairs where a task's seed-data expert differs from
        ``expert`` (no suite uses it now: robosuite's Door and Lift are both scripted)
    """

    key: str
    display: str
    prefix: str
    tasks: tuple[str, ...]
    entry_point: str
    max_steps: int
    reward_floor: float
    rs_offset: float | None
    expert: str | None
    seed_steps: int
    paper_steps: int | None
    task_experts: tuple[tuple[str, str], ...] = ()

    def expert_of(self, task: str | None) -> str | None:
        """The expert that records a task's seed data (``expert`` unless ``task_experts`` names one)."""
        return dict(self.task_experts).get(task, self.expert) if task is not None else self.expert

    def env_names(self) -> list[str]:
        """Env names without namespace and version: ``PixelMountainCar``, ``MetaWorld-reach``, ..."""
        return [f"{self.prefix}{task}" for task in self.tasks] if self.tasks else [self.prefix]

    def task_kwargs(self, task: str | None) -> dict[str, str]:
        """Keyword arguments of the entry point for a task."""
        return {"task": task} if task is not None else {}


SUITES: dict[str, Suite] = {
    suite.key: suite
    for suite in (
        Suite(
            key="mountain_car",
            display="Mountain Car",
            prefix="PixelMountainCar",
            tasks=(),
            entry_point="sb3_raif.envs.mountain_car:make_mountain_car",
            max_steps=100,
            reward_floor=-200.0,
            rs_offset=1.1,
            expert="ppo",
            seed_steps=1000,
            paper_steps=1_000_000,
        ),
        Suite(
            key="metaworld",
            display="Meta-World",
            prefix="MetaWorld-",
            tasks=(
                "button-press",
                "drawer-close",
                "window-open",
                "handle-pull",
                "door-close",
                "door-open",
                "reach",
                "pick-place",
                "push",
                "soccer",
                "plate-slide",
                "disassemble",
                "lever-pull",
                "button-press-wall",  # beyond Table 2: Figure 3's second panel
            ),
            entry_point="sb3_raif.envs.metaworld:make_metaworld",
            max_steps=160,
            reward_floor=-480.0,
            rs_offset=3.1,
            expert="scripted",
            seed_steps=3300,
            paper_steps=3_000_000,
        ),
        Suite(
            key="robosuite",
            display="robosuite",
            prefix="Robosuite-",
            tasks=("Door", "Lift"),
            entry_point="sb3_raif.envs.robosuite:make_robosuite",
            max_steps=500,
            reward_floor=0.0,
            rs_offset=1.0,
            expert="scripted",
            seed_steps=20_000,
            paper_steps=5_000_000,
        ),
        Suite(
            key="fetch",
            display="Fetch",
            prefix="Fetch-",
            tasks=("Reach", "Push"),
            entry_point="sb3_raif.envs.fetch:make_fetch",
            max_steps=50,
            reward_floor=-50.0,
            rs_offset=None,
            expert="scripted",
            seed_steps=1000,
            paper_steps=None,
        ),
    )
}


def _name(env_id: str) -> str:
    return env_id.split("/", 1)[1] if env_id.startswith(f"{NAMESPACE}/") else env_id


def suite_of(env_id: str | None) -> Suite | None:
    """The suite of an ``sb3_raif/...`` env id (pixel or ``-State`` twin), or None if it has none."""
    if not env_id:
        return None
    name = _name(env_id)
    for suite in SUITES.values():
        if name.startswith(suite.prefix):
            return suite
    return None


def task_of(env_id: str) -> str | None:
    """The task of an ``sb3_raif/<prefix><task>[-State]-v0`` id (None for a suite without tasks)."""
    suite = suite_of(env_id)
    if suite is None:
        raise ValueError(f"{env_id!r} is not an sb3_raif env id; known: {', '.join(pixel_env_ids())}")
    if not suite.tasks:
        return None
    rest = _name(env_id)[len(suite.prefix) :].rsplit("-", 1)[0]  # drop the version
    return rest[: -len("-State")] if rest.endswith("-State") else rest


def pixel_env_ids() -> list[str]:
    """Every pixel (image or multi-camera) env id, suite by suite."""
    return [f"{NAMESPACE}/{name}-v0" for suite in SUITES.values() for name in suite.env_names()]


def state_env_ids() -> list[str]:
    """Every state twin id (``sb3_raif/<Name>-State-v0``)."""
    return [f"{NAMESPACE}/{name}-State-v0" for suite in SUITES.values() for name in suite.env_names()]


def dataset_id(env_id: str) -> str:
    """The Minari id of an env's seed data: ``sb3_raif/mountain-car-expert-v0``,
    ``sb3_raif/metaworld-reach-expert-v0``, ``sb3_raif/robosuite-door-expert-v0``."""
    suite = suite_of(env_id)
    if suite is None:
        raise ValueError(f"{env_id!r} is not an sb3_raif env id; known: {', '.join(pixel_env_ids())}")
    task = task_of(env_id)
    stem = suite.key.replace("_", "-") if task is None else f"{suite.key}-{task.lower()}"
    return f"{NAMESPACE}/{stem}-expert-v0"
