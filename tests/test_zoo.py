"""rl-zoo3 runs of RAIF and the dreamer baseline: ``python -m sb3_raif.zoo train|enjoy``."""

import csv
import sys

import numpy as np
import pytest
import yaml

import sb3_raif  # noqa: F401
from sb3_raif import RAIF, Dreamer
from sb3_raif.common.presets import get_preset
from sb3_raif.envs.suites import pixel_env_ids, state_env_ids
from sb3_raif.zoo import HYPERPARAMS_DIR, hyperparams_block, hyperparams_file
from sb3_raif.zoo.__main__ import main, with_defaults

ENV_ID = "sb3_raif/PixelMountainCar-v0"
DEBUG = [
    "-params", "preset:'debug'", "batch_size:4", "sequence_length:8", "imagination_horizon:3",
    "learning_starts:64", "train_ratio:8", "buffer_size:2000",
]  # fmt: skip


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A fresh working directory with its own Minari storage holding a small seed dataset."""
    from sb3_raif.experts.collect import collect_dataset

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    collect_dataset(ENV_ID, "heuristic", 150, "sb3_raif/mountain-car-expert-v0", seed=0)
    argv = sys.argv
    yield tmp_path
    sys.argv = argv


def test_every_registered_id_has_a_block():
    for algo, ids in (
        ("raif", pixel_env_ids()),
        ("dreamer", pixel_env_ids()),
        ("daivpg", pixel_env_ids()),
        ("himst", pixel_env_ids()),
        ("ppo", pixel_env_ids() + state_env_ids()),
        ("sac", pixel_env_ids() + state_env_ids()),
    ):
        blocks = yaml.load(hyperparams_file(algo).read_text(), Loader=yaml.UnsafeLoader)
        missing = [env_id for env_id in ids if env_id not in blocks]
        assert not missing, (algo, missing)
    raif = yaml.load((HYPERPARAMS_DIR / "raif.yml").read_text(), Loader=yaml.UnsafeLoader)
    # the batches and horizons are the presets' own, the authors' settings; mountain car's block
    # halves the batch and acts on the posterior's mode (docs/notes/robustness.md)
    batches = {name: get_preset(name).group("batch") for name in ("tiny", "medium")}
    assert raif[ENV_ID]["preset"] == "tiny" and batches["tiny"] == dict(
        batch_size=16, sequence_length=64, imagination_horizon=8
    )
    assert raif[ENV_ID]["batch_size"] == 8 and raif[ENV_ID]["policy_kwargs"] == "dict(acting_latent='mode')"
    reach = raif["sb3_raif/MetaWorld-reach-v0"]
    assert reach["preset"] == "medium" and batches["medium"] == dict(
        batch_size=6, sequence_length=20, imagination_horizon=4
    )
    assert reach["expert_data"] == "sb3_raif/metaworld-reach-expert-v0"
    for algo in ("raif", "dreamer", "daivpg", "himst"):
        for env_id, block in yaml.load(hyperparams_file(algo).read_text(), Loader=yaml.UnsafeLoader).items():
            batch = get_preset(block["preset"]).group("batch")
            repeated = sorted(key for key in set(block) & set(batch) if block[key] == batch[key])
            assert not repeated, f"{algo}.yml {env_id} repeats its preset's {repeated}"


def test_defaults_are_added_only_where_missing():
    args = with_defaults("train", ["--algo", "raif", "--env", ENV_ID])
    assert args[-4:] == ["--gym-packages", "sb3_raif", "--conf-file", str(hyperparams_file("raif"))]
    mine = with_defaults("train", ["--algo", "raif", "-conf", "mine.yml", "--gym-packages", "x"])
    assert mine == ["--algo", "raif", "-conf", "mine.yml", "--gym-packages", "x"]
    assert "--conf-file" not in with_defaults("enjoy", ["--algo", "raif"])


def _run_dir(algo: str):
    from pathlib import Path

    return Path("logs") / algo / "sb3_raif-PixelMountainCar-v0_1"  # rl-zoo3 replaces "/" by "-"


@pytest.mark.parametrize("algo, cls", [("raif", RAIF), ("dreamer", Dreamer)])
def test_train_then_enjoy_with_rl_zoo3(workdir, algo, cls, monkeypatch):
    main(["train", "--algo", algo, "--env", ENV_ID, "-n", "400", "--seed", "0", "--eval-freq", "200",
          "--eval-episodes", "1", "-f", "logs", *DEBUG])  # fmt: skip
    run = _run_dir(algo)
    model_file = run / "sb3_raif-PixelMountainCar-v0.zip"
    assert model_file.exists() and (run / "sb3_raif-PixelMountainCar-v0" / "config.yml").exists()
    with open(run / "0.monitor.csv") as handle:
        handle.readline()  # the Monitor's JSON header
        rows = list(csv.DictReader(handle))
    assert rows and "is_success" in rows[0], "Monitor CSVs carry is_success for rl-zoo3's plots"
    evaluations = np.load(run / "evaluations.npz")
    assert evaluations["timesteps"].tolist() == [200, 400]
    model = cls.load(model_file)
    assert type(model) is cls and model.num_timesteps == 400
    assert model._n_updates_done > 0
    assert model.policy.preset.name == "debug" and model.batch_size == 4
    _check_rl_zoo3_plots_read_the_run(algo, monkeypatch)
    parts = (model.policy.crspp, model.policy.info_gain)
    assert all(p is None for p in parts) if algo == "dreamer" else all(p is not None for p in parts)

    # enjoy: rl-zoo3's loop must carry the recurrent state and reset it at episode starts.
    calls = []
    original = RAIF.predict

    def spy(self, observation, state=None, episode_start=None, deterministic=False):
        calls.append((state is None, np.array(episode_start, bool).copy()))
        return original(self, observation, state, episode_start, deterministic)

    monkeypatch.setattr(RAIF, "predict", spy)
    main(["enjoy", "--algo", algo, "--env", ENV_ID, "-f", "logs", "--no-render", "-n", "120"])
    assert len(calls) == 120
    assert calls[0][0] and calls[0][1].all(), "the first call starts an episode without a state"
    assert not any(fresh for fresh, _ in calls[1:]), "later calls pass the returned state back"
    starts = [i for i, (_, start) in enumerate(calls) if start.any()]
    assert starts[0] == 0 and len(starts) >= 2, "an episode end marks the next call as a start"


def _check_rl_zoo3_plots_read_the_run(algo, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rl_zoo3.plots.plot_train import plot_train

    shown = []
    monkeypatch.setattr(plt, "show", lambda: shown.append(plt.gcf()))
    for axis in ("success", "reward"):
        sys.argv = [
            "plot_train",
            "-a",
            algo,
            "-e",
            "PixelMountainCar-v0",
            "-f",
            "logs",
            "-w",
            "2",
            "-y",
            axis,
        ]
        plot_train()
    assert all(len(figure.axes[0].lines) == 1 for figure in shown), "one curve per run, success and reward"
    plt.close("all")


def test_a_missing_seed_dataset_is_made_first(tmp_path, monkeypatch):
    from sb3_raif.experts.seed_data import ensure_seed_data

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    monkeypatch.setenv("SB3_RAIF_EXPERTS", str(tmp_path / "experts"))
    messages = []
    dataset = ensure_seed_data("sb3_raif/MetaWorld-reach-v0", steps=160, progress=False, log=messages.append)
    assert dataset == "sb3_raif/metaworld-reach-expert-v0"
    assert any("recording 160 expert steps" in m for m in messages)
    messages.clear()
    assert ensure_seed_data("sb3_raif/MetaWorld-reach-v0", log=messages.append) == dataset
    assert not messages, "an existing dataset is reused"


def test_seed_data_that_needs_a_trained_expert_names_the_command(tmp_path, monkeypatch):
    from sb3_raif.experts.seed_data import SeedDataMissing, ensure_seed_data

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    monkeypatch.setenv("SB3_RAIF_EXPERTS", str(tmp_path / "experts"))
    import dataclasses

    from sb3_raif.envs.suites import SUITES

    # a suite whose seed data comes from a trained (SAC) expert, none trained yet
    trained = dataclasses.replace(SUITES["robosuite"], expert="sac")
    monkeypatch.setattr("sb3_raif.experts.seed_data.suite_of", lambda _env_id: trained)
    with pytest.raises(
        SeedDataMissing, match=r"python -m sb3_raif\.experts seed --env sb3_raif/Robosuite-Door-v0"
    ):
        ensure_seed_data("sb3_raif/Robosuite-Door-v0", train_missing=False)

    no_expert = dataclasses.replace(SUITES["fetch"], expert=None)
    monkeypatch.setattr("sb3_raif.experts.seed_data.suite_of", lambda _env_id: no_expert)
    with pytest.raises(ValueError, match="no expert is defined"):
        ensure_seed_data("sb3_raif/Fetch-Reach-v0")


def test_usage_error():
    with pytest.raises(SystemExit) as error:
        main(["fly"])
    assert error.value.code == 2


def test_an_algorithm_without_a_hyperparameter_file_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--algo", "raiff", "--env", "sb3_raif/PixelMountainCar-v0"])
    assert exit_info.value.code == 2
    assert "error: no hyperparameter file for 'raiff'" in capsys.readouterr().err


def test_continue_from_a_checkpoint_loads_its_replay_buffer(workdir, capsys):
    from sb3_raif.common.checkpoints import checkpoint_of, latest_checkpoint

    callback = "'sb3_raif.common.checkpoints.KeepLastCheckpoints': dict(save_freq=100, save_path='ckpt')"
    saver = f"callback:[{{{callback}}}]"
    main(["train", "--algo", "raif", "--env", ENV_ID, "-n", "200", "-f", "logs", *DEBUG, saver])
    checkpoint = latest_checkpoint("ckpt")
    assert checkpoint.steps == 200 and checkpoint.replay_buffer is not None
    assert checkpoint_of(checkpoint.model) == checkpoint
    assert checkpoint_of("elsewhere/model.zip") is None
    capsys.readouterr()
    main(
        [
            "train",
            "--algo",
            "raif",
            "--env",
            ENV_ID,
            "-n",
            "80",
            "-f",
            "logs",
            "-i",
            str(checkpoint.model),
            *DEBUG,
        ]
    )
    out = capsys.readouterr().out
    assert f"Loading the checkpoint's replay buffer {checkpoint.replay_buffer}" in out
    continued = RAIF.load(
        _run_dir("raif").with_name("sb3_raif-PixelMountainCar-v0_2") / "sb3_raif-PixelMountainCar-v0.zip"
    )
    at_checkpoint = RAIF.load(checkpoint.model)._n_updates_done
    assert at_checkpoint > 0
    assert continued._n_updates_done > at_checkpoint, "the continued run kept the counters and trained on"


def test_preset_fields_from_the_command_line_and_from_a_yml_mapping(workdir):
    main(["train", "--algo", "raif", "--env", ENV_ID, "-n", "70", "-f", "logs", *DEBUG,
          "preset_kwargs:dict(kl_dyn=0.4)"])  # fmt: skip
    assert RAIF.load(_run_dir("raif") / "sb3_raif-PixelMountainCar-v0.zip").policy.preset.kl_dyn == 0.4
    block = hyperparams_block(hyperparams_file("raif"), ENV_ID)
    block.update(preset="debug", learning_starts=64, buffer_size=2000, preset_kwargs={"deter": 24})
    (workdir / "mine.yml").write_text(yaml.safe_dump({ENV_ID: block}))
    main(["train", "--algo", "raif", "--env", ENV_ID, "-n", "70", "-f", "logs", "-conf", "mine.yml"])
    second = _run_dir("raif").with_name("sb3_raif-PixelMountainCar-v0_2") / "sb3_raif-PixelMountainCar-v0.zip"
    assert RAIF.load(second).policy.preset.deter == 24
