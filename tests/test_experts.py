"""Experts (train / evaluate / load), seed-data collection into Minari and reading it back."""

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import sb3_raif  # noqa: F401
from sb3_raif.experts import Expert, expert_dir, load_expert, metaworld_task, state_env_id
from sb3_raif.experts.__main__ import main as experts_main

MC = "sb3_raif/PixelMountainCar-v0"
MC_STATE = "sb3_raif/PixelMountainCar-State-v0"

minari = pytest.importorskip("minari")


@pytest.fixture
def datasets_path(tmp_path, monkeypatch):
    path = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path))
    return path


def test_state_twin_and_names():
    assert state_env_id(MC) == MC_STATE
    assert state_env_id(MC_STATE) == MC_STATE
    assert state_env_id("sb3_raif/MetaWorld-door-open-v0") == "sb3_raif/MetaWorld-door-open-State-v0"
    assert metaworld_task("sb3_raif/MetaWorld-door-open-State-v0") == "door-open"
    assert expert_dir(MC, "ppo", root="x").as_posix() == "x/PixelMountainCar-State-v0/ppo"
    with pytest.raises(
        ValueError, match=r"unknown environment id 'sb3_raif/Nope-v0'.*PixelMountainCar-State-v0"
    ):
        state_env_id("sb3_raif/Nope-v0")


@pytest.mark.timeout(60)
@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_train_cli_writes_model_and_json(algo, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # rl-zoo3 finds nothing stray here; the yml comes from the checkout
    args = [
        "train",
        "--env",
        MC_STATE,
        "--algo",
        algo,
        "--n-timesteps",
        "256",
        "--eval-episodes",
        "3",
        "--no-progress",
        "--verbose",
        "0",
    ]
    if algo == "ppo":
        args += ["--out", str(tmp_path / "ppo_expert")]
        folder = tmp_path / "ppo_expert"
    else:  # the default place: $SB3_RAIF_EXPERTS/<env>/<algo>/
        monkeypatch.setenv("SB3_RAIF_EXPERTS", str(tmp_path / "root"))
        folder = tmp_path / "root" / "PixelMountainCar-State-v0" / "sac"
    assert experts_main(args) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["algo"] == algo and summary["env_id"] == MC_STATE
    assert (folder / "model.zip").exists()
    info = json.loads((folder / "expert.json").read_text())
    for key in ("success_rate", "mean_return", "episodes", "timesteps", "wall_time_s"):
        assert key in info, key
    assert info["episodes"] == 3 and info["timesteps"] >= 256 and 0.0 <= info["success_rate"] <= 1.0
    assert info["hyperparams"]["policy"] == "MlpPolicy"  # read from zoo_hyperparams/<algo>.yml
    assert (folder / "vecnormalize.pkl").exists() == (algo == "ppo")  # ppo.yml normalizes, sac.yml not
    assert (folder / "config.yml").exists() and (folder / "episodes.csv").exists()
    # The saved expert loads by path and, for the default place, by algorithm name.
    expert = load_expert(folder if algo == "ppo" else algo, MC)
    action = expert(np.array([-0.5, 0.0], np.float32))
    assert action.shape == (1,) and action.dtype == np.float32 and -1.0 <= action[0] <= 1.0
    with pytest.raises(ValueError, match=r"expects states of shape \(2,\)"):
        expert(np.zeros(3, np.float32))


def test_heuristic_expert_solves_mountain_car():
    from sb3_raif.experts.train import evaluate_expert

    result = evaluate_expert("heuristic", MC, n_episodes=20)
    assert result["success_rate"] == 1.0 and result["episodes"] == 20
    assert result["mean_length"] < 70  # well within the 100 agent steps
    # On the pixel env, acting on info["state"].
    env = gym.make(MC)
    expert = load_expert("heuristic", MC)
    _, info = env.reset(seed=3)
    for _ in range(100):
        _, _, terminated, truncated, info = env.step(expert(info["state"]))
        if terminated or truncated:
            break
    assert terminated and info["is_success"]


def test_random_policy_is_the_chance_level_and_records_no_seed_data(datasets_path):
    from sb3_raif.experts import random_expert
    from sb3_raif.experts.collect import collect_dataset
    from sb3_raif.experts.train import evaluate_expert

    state = np.zeros(2, np.float32)
    first, again = random_expert(MC, seed=1), random_expert(MC, seed=1)
    draws = np.stack([first(state) for _ in range(50)])
    np.testing.assert_array_equal(draws, np.stack([again(state) for _ in range(50)]))  # seeded
    assert draws.shape == (50, 1) and np.all(np.abs(draws) <= 1.0) and draws.std() > 0.3
    chance = evaluate_expert("random", MC, n_episodes=10)
    assert chance["success_rate"] < 0.5 and chance["mean_length"] > 90  # the heuristic needs ~53 steps
    with pytest.raises(ValueError, match="chance level, not an expert"):
        collect_dataset(MC, "random", 10, "sb3_raif/random-v0")
    assert not datasets_path.exists() or not any(datasets_path.rglob("*.hdf5"))


def test_scripted_expert_for_metaworld():
    expert = load_expert("scripted", "sb3_raif/MetaWorld-button-press-v0")
    env = gym.make("sb3_raif/MetaWorld-button-press-State-v0")
    obs, _ = env.reset(seed=0)
    success = False
    for _ in range(120):
        action = expert(obs)
        assert action.shape == (4,) and np.all(np.abs(action) <= 1.0)  # clipped to the action space
        obs, _, _, _, info = env.step(action)
        success |= info["is_success"]
    assert success


def test_unknown_env_algo_and_expert_errors(tmp_path):
    from sb3_raif.experts.train import train_expert

    with pytest.raises(ValueError, match="unknown environment id"):
        train_expert("sb3_raif/NoSuchEnv-v0", "ppo", out=tmp_path)
    with pytest.raises(ValueError, match=r"unknown algorithm 'foo'.*ppo.*sac.*scripted"):
        train_expert(MC_STATE, "foo", out=tmp_path)
    with pytest.raises(
        ValueError, match="'scripted' expert exists for the metaworld, fetch, robosuite suites"
    ):
        load_expert("scripted", MC)
    with pytest.raises(FileNotFoundError, match=r"no td3 expert .* train one with"):
        load_expert("td3", MC)
    with pytest.raises(ValueError, match="unknown expert 'bogus'"):
        load_expert("bogus", MC)
    with pytest.raises(ValueError, match=r"n_timesteps must be >= 1"):
        train_expert(MC_STATE, "ppo", n_timesteps=0, out=tmp_path)
    with pytest.raises(ValueError, match=r"CartPole-v1 acts in Discrete\(2\): an expert here needs a Box"):
        train_expert("CartPole-v1", "ppo", n_timesteps=10, out=tmp_path)


def test_train_cli_names_a_bad_override(capsys):
    from sb3_raif.experts.__main__ import main

    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--env", MC_STATE, "-params", "learning_rate:abc"])
    assert exit_info.value.code == 2
    assert "-params learning_rate:abc: expected key:value items with Python values" in capsys.readouterr().err


def test_cli_reports_errors_with_exit_code_2():
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "sb3_raif.experts",
            "train",
            "--env",
            "sb3_raif/Nope-v0",
            "--algo",
            "heuristic",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert "error: unknown environment id 'sb3_raif/Nope-v0'" in out.stderr


@pytest.mark.timeout(60)
def test_collection_round_trip(datasets_path, capsys):
    from sb3_raif.common.datasets import load_episodes

    args = [
        "collect",
        "--env",
        MC,
        "--expert",
        "heuristic",
        "--steps",
        "300",
        "--dataset-id",
        "test/mc-heuristic",
        "--no-progress",
    ]
    assert experts_main(args) == 0
    assert "test/mc-heuristic-v0" in capsys.readouterr().out  # -v0 added
    assert (
        datasets_path / "test" / "mc-heuristic-v0" / "data"
    ).is_dir()  # local storage, MINARI_DATASETS_PATH

    # Readable with Minari itself.
    dataset = minari.load_dataset("test/mc-heuristic-v0")
    assert dataset.total_steps >= 300 and dataset.total_episodes >= 5
    assert dataset.observation_space == gym.make(MC).observation_space
    raw = list(dataset.iterate_episodes())
    assert all(ep.terminations[-1] or ep.truncations[-1] for ep in raw)  # whole episodes
    assert sum(len(ep) for ep in raw[:-1]) < 300  # stopped at the first episode end after 300 steps

    episodes = load_episodes("test/mc-heuristic")  # latest version by name
    assert len(episodes) == dataset.total_episodes
    env = gym.make(MC)
    for k, ep in enumerate(episodes):
        n = len(ep["actions"])
        assert ep["observations"].shape == (n + 1, 64, 64, 3) and ep["observations"].dtype == np.uint8
        assert ep["actions"].shape == (n, 1) and ep["actions"].dtype == np.float32
        for key in ("rewards", "terminations", "truncations", "is_expert", "is_success"):
            assert ep[key].shape == (n,), key
        assert ep["is_expert"].all()
        # Mountain car: success at the goal ends the episode, so the flag is set on the last step only.
        assert ep["is_success"][-1] and not ep["is_success"][:-1].any()
        np.testing.assert_array_equal(ep["is_success"], ep["terminations"])
        # -1 per physics step, 0 on the success step; the goal ends the action repeat early.
        assert ep["rewards"][-1] in (0.0, -1.0) and np.all(ep["rewards"][:-1] == -2.0)
        if k == 0:  # exact frames: replay the episode
            obs, info = env.reset(seed=0)
            np.testing.assert_array_equal(obs, ep["observations"][0])
            for t in range(n):
                obs, *_ = env.step(ep["actions"][t])
                np.testing.assert_array_equal(obs, ep["observations"][t + 1])
            np.testing.assert_allclose(ep["states"][0], gym.make(MC).reset(seed=0)[1]["state"])

    # The same id again is refused unless overwritten.
    from sb3_raif.experts.collect import collect_dataset

    with pytest.raises(ValueError, match="exists already"):
        collect_dataset(MC, "heuristic", 10, "test/mc-heuristic-v0")
    again = collect_dataset(MC, "heuristic", 10, "test/mc-heuristic-v0", overwrite=True, epsilon=1.0)
    assert again.total_episodes == 1
    (ep,) = load_episodes("test/mc-heuristic-v0")
    assert not ep["is_expert"].any()  # epsilon 1: every action random


def test_mismatched_dataset_fails_clearly(datasets_path):
    from sb3_raif.common.datasets import check_spaces, load_episodes
    from sb3_raif.experts.collect import collect_dataset

    collect_dataset(MC, "heuristic", 5, "test/tiny-v0")
    image = spaces.Box(0, 255, (64, 64, 3), np.uint8)
    metaworld_obs = spaces.Dict({k: image for k in ("cam0", "cam1", "cam2")})
    with pytest.raises(
        ValueError, match=r"dataset observation is a Box .*env expects a Dict with keys \['cam0'"
    ):
        load_episodes("test/tiny-v0", observation_space=metaworld_obs)
    with pytest.raises(ValueError, match=r"has shape \(64, 64, 3\), env expects \(3, 64, 64\)"):
        load_episodes("test/tiny-v0", observation_space=spaces.Box(0, 255, (3, 64, 64), np.uint8))
    with pytest.raises(ValueError, match=r"actions have shape \(1,\), env expects \(4,\)"):
        load_episodes("test/tiny-v0", action_space=spaces.Box(-1, 1, (4,), np.float32))
    with pytest.raises(ValueError, match="action bounds"):
        load_episodes("test/tiny-v0", action_space=spaces.Box(-2, 2, (1,), np.float32))
    # Matching spaces pass.
    env = gym.make(MC)
    assert load_episodes("test/tiny-v0", env.observation_space, env.action_space)
    # Dict datasets: keys, then each key's shape.
    chw = spaces.Dict({k: spaces.Box(0, 255, (3, 64, 64), np.uint8) for k in ("cam0", "cam1", "cam2")})
    with pytest.raises(
        ValueError, match=r"observation key 'cam0' has shape \(3, 64, 64\), env expects \(64, 64, 3\)"
    ):
        check_spaces(chw, env.action_space, metaworld_obs)
    with pytest.raises(ValueError, match=r"keys \['cam0', 'cam1'\] differ .*missing \['cam2'\]"):
        check_spaces(spaces.Dict({"cam0": image, "cam1": image}), env.action_space, metaworld_obs)
    # Unknown ids list the local datasets.
    with pytest.raises(
        FileNotFoundError, match=r"no Minari dataset 'nope-v0' .*local datasets: test/tiny-v0"
    ):
        load_episodes("nope-v0")


def test_expert_predict_follows_sb3_protocol():
    expert = load_expert("heuristic", MC)
    assert isinstance(expert, Expert)
    actions, state = expert.predict(np.array([[0.0, 0.01], [0.0, -0.01]], np.float32))
    assert state is None
    np.testing.assert_array_equal(actions, [[1.0], [-1.0]])
