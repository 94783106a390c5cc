import os

from setuptools import find_packages, setup

with open(os.path.join(os.path.dirname(__file__), "sb3_raif", "version.txt")) as file_handler:
    __version__ = file_handler.read().strip()

with open(os.path.join(os.path.dirname(__file__), "README.md"), encoding="utf-8") as file_handler:
    long_description = file_handler.read()

extras = {
    "metaworld": ["metaworld>=3.1.1"],
    "robosuite": ["robosuite>=1.5.2", "h5py"],
    "robotics": ["gymnasium-robotics>=1.4.2"],
    "zoo": ["rl-zoo3>=2.9.2", "seaborn"],  # seaborn: rl-zoo3's plotting scripts import it
    # Ray's core only: its tune/data extras need pyarrow >= 23, which needs numpy 2 (numpy stays < 2
    # for robosuite); the benchmark runs plain Ray tasks.
    "distributed": ["ray>=2.40"],
    "data": ["minari[hdf5]>=0.5.0"],
    # TensorBoard's add_video (OpenLoopPredictionCallback) imports moviepy.editor, gone in moviepy 2.
    "video": ["moviepy>=1.0.3,<2"],
    "docs": ["sphinx>=8", "sphinx-rtd-theme>=3", "myst-parser>=4"],
    "test": ["pytest>=8", "pytest-xdist", "hypothesis", "ruff", "pytest-timeout", "mypy"],
}
extras["all"] = sorted({req for name, reqs in extras.items() if name not in ("test", "docs") for req in reqs})

setup(
    name="sb3-raif",
    version=__version__,
    description="R-AIF (robust active inference) for Stable-Baselines3: a pixel world-model agent "
    "for sparse-reward, goal-varying robot tasks",
    long_description=long_description,
    long_description_content_type="text/markdown",
    packages=find_packages(exclude=["tests", "tests.*", "benchmarks"]),
    package_data={
        "sb3_raif": ["py.typed", "version.txt", "data/*.json"],
        "sb3_raif.zoo": ["hyperparams/*.yml"],
    },
    python_requires=">=3.10",
    install_requires=[
        "stable-baselines3>=2.9.2",
        "gymnasium>=1.0",
        "torch>=2.3",
        "numpy>=1.24,<2",
        "mujoco>=3.1",
        "opencv-python-headless>=4.8",
        "tqdm",
        "rich",
        "matplotlib",
        "tensorboard",
    ],
    extras_require=extras,
    license="MIT",
)
