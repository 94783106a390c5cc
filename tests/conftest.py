import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


class Pumping(gym.ActionWrapper):
    """Replaces the agent's action by the energy-pumping controller: every episode succeeds."""

    def action(self, action):
        velocity = self.env.unwrapped.state[1]
        return np.array([1.0 if velocity >= 0 else -1.0], np.float32)


@pytest.fixture
def pumping_env():
    """A factory of pixel mountain car envs that every episode solves (the expert acts)."""
    import sb3_raif  # noqa: F401

    return lambda: Pumping(gym.make("sb3_raif/PixelMountainCar-v0"))


@pytest.fixture(scope="session")
def mountain_car_seed_data(tmp_path_factory):
    """A Minari root holding 200 steps of the heuristic expert on pixel mountain car
    (``sb3_raif/mountain-car-expert-v0``); point ``MINARI_DATASETS_PATH`` at it to use it."""
    from sb3_raif.experts.collect import collect_dataset

    root = tmp_path_factory.mktemp("datasets")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MINARI_DATASETS_PATH", str(root))
        collect_dataset(
            "sb3_raif/PixelMountainCar-v0", "heuristic", 200, "sb3_raif/mountain-car-expert-v0", seed=0
        )
    return root


@pytest.fixture
def load_script():
    """``load_script("benchmarks/speed.py")``: a script of the repository imported as a module."""

    def load(relative: str):
        path = REPO / relative
        spec = importlib.util.spec_from_file_location(path.stem.replace("-", "_"), path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load
