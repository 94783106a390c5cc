"""The suites module: one home for every suite's facts, and the registration built from it."""

import gymnasium as gym
import pytest

import sb3_raif  # noqa: F401
from sb3_raif.envs.suites import SUITES, dataset_id, pixel_env_ids, state_env_ids, suite_of, task_of


def test_every_registered_id_belongs_to_a_suite_with_its_time_limit():
    ids = pixel_env_ids() + state_env_ids()
    assert len(ids) == 2 * (1 + 14 + 2 + 2)  # Table 2's 13 Meta-World tasks and button-press-wall
    for env_id in ids:
        suite = suite_of(env_id)
        assert suite is not None
        assert gym.spec(env_id).max_episode_steps == suite.max_steps
    assert [k for k, s in SUITES.items() if s.paper_steps] == ["mountain_car", "metaworld", "robosuite"]


@pytest.mark.parametrize(
    "env_id, suite, task, dataset",
    [
        ("sb3_raif/PixelMountainCar-v0", "mountain_car", None, "sb3_raif/mountain-car-expert-v0"),
        ("sb3_raif/PixelMountainCar-State-v0", "mountain_car", None, "sb3_raif/mountain-car-expert-v0"),
        (
            "sb3_raif/MetaWorld-button-press-v0",
            "metaworld",
            "button-press",
            "sb3_raif/metaworld-button-press-expert-v0",
        ),
        ("sb3_raif/MetaWorld-reach-State-v0", "metaworld", "reach", "sb3_raif/metaworld-reach-expert-v0"),
        ("sb3_raif/Robosuite-Door-v0", "robosuite", "Door", "sb3_raif/robosuite-door-expert-v0"),
        ("sb3_raif/Fetch-Push-v0", "fetch", "Push", "sb3_raif/fetch-push-expert-v0"),
    ],
)
def test_suite_task_and_dataset_of_an_id(env_id, suite, task, dataset):
    assert suite_of(env_id).key == suite
    assert task_of(env_id) == task
    assert dataset_id(env_id) == dataset


def test_foreign_ids():
    assert suite_of("Pendulum-v1") is None and suite_of(None) is None
    with pytest.raises(ValueError, match="not an sb3_raif env id"):
        dataset_id("Pendulum-v1")
