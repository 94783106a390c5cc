"""Multi-run benchmarks on local Ray, resumable runs, and the paper-style report of their logs."""

import json
import re

import numpy as np
import pytest

import sb3_raif  # noqa: F401
from sb3_raif.benchmark import _done_line, run_benchmark
from sb3_raif.benchmark import main as benchmark_main
from sb3_raif.zoo.logs import find_runs, read_monitor_episodes
from sb3_raif.zoo.report import (
    episodes_until,
    first_step_reaching,
    format_table2,
    load_paper_table,
    write_report,
)
from sb3_raif.zoo.runner import DONE_FILE, TIMING_FILE, _monitor_keywords, run, run_dir, trim_monitors

ENV_ID = "sb3_raif/PixelMountainCar-v0"
# Train ratio 8: an update per 4 env steps. These tests check the runs' files, resumes and reports,
# not learning; at 32 the updates took a third of the file's time.
DEBUG = {
    "preset": "debug", "batch_size": 4, "sequence_length": 8, "imagination_horizon": 3,
    "learning_starts": 64, "train_ratio": 8, "buffer_size": 2000,
}  # fmt: skip


@pytest.fixture
def seed_data(tmp_path, monkeypatch):
    from sb3_raif.experts.collect import collect_dataset

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    collect_dataset(ENV_ID, "heuristic", 150, "sb3_raif/mountain-car-expert-v0", seed=0)
    return tmp_path


def test_benchmark_on_local_ray_then_report_then_skip(seed_data):
    out = seed_data / "bench"
    lines = []
    results = run_benchmark(
        ["raif", "dreamer"], [ENV_ID], seeds=2, steps=250, out=str(out), cpus_per_run=1,
        hyperparams={"*": DEBUG}, checkpoint_freq=100, log=lines.append,
    )  # fmt: skip
    assert sorted((r["algo"], r["seed"], r["status"]) for r in results) == [
        ("dreamer", 0, "done"), ("dreamer", 1, "done"), ("raif", 0, "done"), ("raif", 1, "done"),
    ]  # fmt: skip
    assert len(lines) == 4 and all("done" in line for line in lines), "one line per finished run"
    for result in results:  # each line gives the run's own training time, not its time in the queue
        line = next(x for x in lines if f"{result['algo']} {ENV_ID} seed {result['seed']}:" in x)
        assert f"250 steps, {result['wall_time_s']:.0f} s of training" in line
    for result in results:
        folder = run_dir(out, result["algo"], ENV_ID, result["seed"])
        assert (folder / "sb3_raif-PixelMountainCar-v0.zip").exists()
        assert json.loads((folder / DONE_FILE).read_text())["num_timesteps"] == 250
        # the checkpoint at 200 steps gave way to the one at the run's end, to go on from
        assert [p.name for p in folder.glob("rl_model_*_steps.zip")] == ["rl_model_250_steps.zip"]
    assert {(r.algo, r.seed) for r in find_runs(out)} == {
        ("raif", 0),
        ("raif", 1),
        ("dreamer", 0),
        ("dreamer", 1),
    }

    report = seed_data / "report"
    summary = write_report(out, report)
    mc = summary[ENV_ID]
    assert set(mc) == {"raif", "dreamer"} and mc["raif"]["seeds"] == 2
    assert set(mc["raif"]) >= {"acr_mean", "acr_std", "rs_mean", "rs_std", "sr_mean", "sr_std", "env_steps",
                               "seeds", "first_step_sr_0.9"}  # fmt: skip
    assert json.loads((report / "summary.json").read_text()) == summary
    # at an equal, smaller budget: only the episodes that had ended by then
    cut = min(s["env_steps"] for s in mc["raif"]["per_seed"]) - 1
    limited = write_report(out, seed_data / "report_cut", until_step=cut)[ENV_ID]["raif"]
    assert all(s["env_steps"] <= cut for s in limited["per_seed"])
    assert limited["wall_time_s"] is None  # the runs' times are of their whole budget
    whole = write_report(out, seed_data / "report_whole", until_step=10**6)[ENV_ID]["raif"]
    assert whole["wall_time_s"] == mc["raif"]["wall_time_s"]  # nothing cut: the times hold
    episodes = [sum(s["episodes"] for s in row["per_seed"]) for row in (limited, mc["raif"])]
    assert episodes[0] < episodes[1]
    assert f"as it stood at {cut:,} env steps" in (seed_data / "report_cut" / "table.md").read_text()
    per_seed = mc["raif"]["per_seed"]
    assert [s["seed"] for s in per_seed] == [0, 1] and all(s["wall_time_s"] > 0 for s in per_seed)
    assert mc["raif"]["wall_time_s"] == pytest.approx(np.mean([s["wall_time_s"] for s in per_seed]))
    table = (report / "table.md").read_text()
    assert "| R-AIF |" in table and "| DreamerV3-style |" in table
    assert "*R-AIF (paper)* | *-68.3 ± 1.0*" in table and "*1,000,000*" in table
    assert (report / "curves_PixelMountainCar-v0.png").stat().st_size > 10_000

    again = []
    results = run_benchmark(["raif", "dreamer"], [ENV_ID], 2, 250, str(out), log=again.append)
    assert {r["status"] for r in results} == {"skipped"} and len(again) == 4

    # a larger budget carries a finished run on from its end; its first 250 steps stay as they were
    folder = run_dir(out, "raif", ENV_ID, 0)
    before, first = read_monitor_episodes(folder), json.loads((folder / DONE_FILE).read_text())
    timing = json.loads((folder / TIMING_FILE).read_text())  # the time up to the end checkpoint
    command_before = (folder / "sb3_raif-PixelMountainCar-v0" / "command.txt").read_text()
    assert timing["steps"] == 250
    # the runner that the benchmark's tasks run (the benchmark's own part, which runs it for a larger
    # --steps or refuses, is tested with the refusal below); no second Ray start
    done = run("raif", ENV_ID, 0, 350, out, hyperparams=DEBUG, checkpoint_freq=100)
    assert done["num_timesteps"] == 350 and done["extended_from"] == 250 and done["resumed_from"] == 250
    assert "carried on from 250" in _done_line(done)
    assert json.loads((folder / "done_250_steps.json").read_text()) == first
    params = folder / "sb3_raif-PixelMountainCar-v0"
    assert (params / "command_250_steps.txt").read_text() == command_before, "the first part's command kept"
    assert json.loads((folder / DONE_FILE).read_text())["num_timesteps"] == 350
    after = read_monitor_episodes(folder)
    n = len(before["return"])
    assert len(after["return"]) > n and all(np.array_equal(after[k][:n], before[k]) for k in before)
    assert done["wall_time_total_s"] == pytest.approx(timing["wall_time_s"] + done["wall_time_s"], abs=0.11)
    (run_log,) = [r for r in find_runs(out) if (r.algo, r.seed) == ("raif", 0)]
    assert run_log.finished


def test_a_finished_run_without_its_end_checkpoint_cannot_go_on(tmp_path, capsys):
    folder = run_dir(tmp_path, "raif", ENV_ID, 0)
    folder.mkdir(parents=True)
    (folder / DONE_FILE).write_text(json.dumps({"num_timesteps": 300}))
    (folder / "rl_model_200_steps.zip").write_bytes(b"")  # made before runs checkpointed their end
    assert run_benchmark(["raif"], [ENV_ID], 1, 300, str(tmp_path))[0]["status"] == "skipped"
    argv = ["--algos", "raif", "--envs", ENV_ID, "--steps", "400", "--out", str(tmp_path)]
    assert benchmark_main(argv) == 2
    error = capsys.readouterr().err
    assert "finished at 300 env steps and cannot go on to 400" in error and "rl_model_200_steps.zip" in error
    assert (folder / DONE_FILE).exists(), "the finished run is left as it was"


def _killed_at_first_checkpoint(monkeypatch, out, where: str):
    """Start raif seed 0 for 300 steps and kill it at its first checkpoint (150 steps): after the
    whole save (``where="_on_rollout_end"``) or after its files, before its timing (``"_prune"``)."""
    from sb3_raif.common.checkpoints import KeepLastCheckpoints

    original = getattr(KeepLastCheckpoints, where)

    def killed(self):
        saving = where == "_prune" or getattr(self, "_pending", False)
        original(self)
        if saving:
            raise RuntimeError("killed after the first checkpoint")

    monkeypatch.setattr(KeepLastCheckpoints, where, killed)
    with pytest.raises(RuntimeError, match="killed"):
        run("raif", ENV_ID, 0, 300, out, hyperparams=DEBUG, checkpoint_freq=150)
    monkeypatch.setattr(KeepLastCheckpoints, where, original)
    return run_dir(out, "raif", ENV_ID, 0)


def test_a_run_killed_halfway_resumes_from_its_checkpoint(seed_data, monkeypatch):
    out = seed_data / "logs"
    folder = _killed_at_first_checkpoint(monkeypatch, out, "_on_rollout_end")
    assert not (folder / DONE_FILE).exists()
    first_part = read_monitor_episodes(folder)
    # an episode the killed attempt ended after its checkpoint: its steps are trained again
    with open(folder / "0.monitor.csv", "a") as handle:
        handle.write("-7.0,60,999.0,False,False\n")  # ended at step 160, past the checkpoint
    timing = json.loads((folder / TIMING_FILE).read_text())
    assert timing["steps"] == 150 and timing["wall_time_s"] > 0
    command = "python -m sb3_raif.benchmark --algos raif --steps 300"
    done = run("raif", ENV_ID, 0, 300, out, hyperparams=DEBUG, checkpoint_freq=150, command=command)
    assert done["resumed_from"] == 150 and done["num_timesteps"] == 300
    # the total time adds the first attempt's time up to its checkpoint to the second attempt's
    assert done["wall_time_total_s"] == pytest.approx(timing["wall_time_s"] + done["wall_time_s"], abs=0.11)
    assert (folder / "sb3_raif-PixelMountainCar-v0" / "command.txt").read_text() == command + "\n"
    # what the result was made with
    packages = {"python", "torch", "stable_baselines3", "rl_zoo3", "gymnasium", "sb3_raif"}
    assert packages <= set(done["versions"])
    assert done["machine"]["cpus"] >= 1 and "platform" in done["machine"]
    assert isinstance(done["machine"]["cpu_model"], str) and isinstance(done["machine"]["cpu_bf16"], bool)
    # the debug preset's 4-channel convs stay float32 on every CPU (precision="auto")
    assert done["compute_path"] == "float32"
    episodes = read_monitor_episodes(folder)
    assert len(episodes["return"]) > len(first_part["return"]), "the Monitor CSV was appended to"
    lines = (folder / "0.monitor.csv").read_text().splitlines()
    assert lines[1] == "r,l,t,is_success,episode_success"
    assert {line.count(",") for line in lines[1:]} == {4}, "the resume appended rows of the same columns"
    np.testing.assert_array_equal(episodes["return"][: len(first_part["return"])], first_part["return"])
    assert -7.0 not in episodes["return"] and episodes["env_steps"][-1] <= 300, "no episode counted twice"
    assert run("raif", ENV_ID, 0, 300, out, hyperparams=DEBUG) == done, "a finished run is skipped"


def test_a_resume_without_the_checkpoints_timing_leaves_the_total_unknown(seed_data, monkeypatch):
    out = seed_data / "logs_timing"
    folder = _killed_at_first_checkpoint(monkeypatch, out, "_prune")
    # killed after the save but before its time was written: the timing is of another checkpoint
    assert not (folder / TIMING_FILE).exists()
    with pytest.raises(FileNotFoundError, match="no finished run"):
        write_report(out, seed_data / "report0")
    assert write_report(out, seed_data / "report1", include_unfinished=True)[ENV_ID]["raif"]["seeds"] == 1
    fresh = run("raif", ENV_ID, 1, 150, out, hyperparams=DEBUG, checkpoint_freq=100)
    assert fresh["resumed_from"] is None and fresh["wall_time_total_s"] == fresh["wall_time_s"]
    # the report leaves the interrupted seed out and says so
    summary = write_report(out, seed_data / "report2")
    assert summary[ENV_ID]["raif"]["seeds"] == 1
    assert summary[ENV_ID]["raif"]["wall_time_s"] == pytest.approx(fresh["wall_time_s"])
    table = (seed_data / "report2" / "table.md").read_text()
    assert f"Left out, not finished: R-AIF {ENV_ID} seed 0." in table
    done = run("raif", ENV_ID, 0, 300, out, hyperparams=DEBUG, checkpoint_freq=150)
    assert done["resumed_from"] == 150 and done["wall_time_total_s"] is None
    summary = write_report(out, seed_data / "report3")
    # a seed without a total time makes the mean unknown rather than wrong
    assert summary[ENV_ID]["raif"]["seeds"] == 2 and summary[ENV_ID]["raif"]["wall_time_s"] is None
    assert "Left out" not in (seed_data / "report3" / "table.md").read_text()
    # the small files alone (no models, no checkpoints: what a results folder keeps) still count
    for path in out.glob("raif/*/*.zip"):
        path.unlink()
    assert write_report(out, seed_data / "report4")[ENV_ID]["raif"]["seeds"] == 2


def _monitor_csv(path, columns, rows):
    body = "\n".join(",".join(str(v) for v in row) for row in rows)
    path.write_text('#{"t_start": 0.0, "env_id": "x"}\n' + ",".join(columns) + "\n" + body + "\n")


def test_a_resume_cuts_the_episodes_that_ended_after_its_checkpoint(tmp_path):
    columns = ["r", "l", "t", "is_success"]
    rows = [[-50, 50, 1.0, 0], [-70, 70, 2.0, 1], [-90, 90, 3.0, 0]]
    _monitor_csv(tmp_path / "0.monitor.csv", columns, rows)
    assert trim_monitors(tmp_path, 120) == 1  # ended at 50, 120 (kept: on the checkpoint), 210
    assert read_monitor_episodes(tmp_path)["env_steps"].tolist() == [50, 120]
    assert trim_monitors(tmp_path, 120) == 0, "cutting again changes nothing"
    assert (tmp_path / "0.monitor.csv").read_text().splitlines()[1] == "r,l,t,is_success"
    # Monitor's rows end with \r\n: the rows kept keep their endings
    (tmp_path / "0.monitor.csv").write_bytes(b'#{"t_start": 0.0}\r\nr,l,t\r\n-5,5,1.0\r\n-9,9,2.0\r\n')
    assert trim_monitors(tmp_path, 10) == 1
    assert (tmp_path / "0.monitor.csv").read_bytes() == b'#{"t_start": 0.0}\r\nr,l,t\r\n-5,5,1.0\r\n'
    _monitor_csv(tmp_path / "0.monitor.csv", columns, rows)
    trim_monitors(tmp_path, 120)
    # two envs stepping together: 240 steps of the run are 120 of each env
    _monitor_csv(tmp_path / "1.monitor.csv", columns, [[-100, 100, 1.5, 0], [-30, 30, 2.5, 1]])
    assert trim_monitors(tmp_path, 240) == 1
    assert read_monitor_episodes(tmp_path)["length"].tolist() == [50, 100, 70]
    assert trim_monitors(tmp_path, 0) == 3 and len(read_monitor_episodes(tmp_path)["length"]) == 0


def test_an_episode_that_succeeded_once_counts_as_a_success(tmp_path):
    # Meta-World continues after success: the last step's is_success is not the episode's success.
    rows = [(-470, 160, 1.0, False, True), (-480, 160, 2.0, False, False), (-10, 160, 3.0, True, True)]
    _monitor_csv(tmp_path / "0.monitor.csv", ["r", "l", "t", "is_success", "episode_success"], rows)
    np.testing.assert_array_equal(read_monitor_episodes(tmp_path)["success"], [True, False, True])
    # a CSV of a run made before episode_success was recorded: the last step's flag
    old = tmp_path / "old"
    old.mkdir()
    rows = [(-80, 40, 1.0, True), (-200, 100, 2.0, False)]
    _monitor_csv(old / "0.monitor.csv", ["r", "l", "t", "is_success"], rows)
    np.testing.assert_array_equal(read_monitor_episodes(old)["success"], [True, False])
    # resuming it keeps its columns (appended rows have no header); a new run records both flags
    assert _monitor_keywords(old, ENV_ID, resuming=True) == ("is_success",)
    assert _monitor_keywords(tmp_path, ENV_ID, resuming=True) == ("is_success", "episode_success")
    assert _monitor_keywords(old, ENV_ID, resuming=False) == ("is_success", "episode_success")
    assert _monitor_keywords(old, "Pendulum-v1", resuming=False) == ("is_success",)  # no EpisodeSuccess there


def test_state_twin_rows_are_the_upper_bound_not_the_best_cell():
    def row(acr, rs, sr):
        return {"acr_mean": acr, "acr_std": 0.0, "rs_mean": rs, "rs_std": 0.0, "sr_mean": sr, "sr_std": 0.0,
                "env_steps": 20_000, "seeds": 1, "first_step_sr_0.9": None, "sr_0.9_seeds": 0}  # fmt: skip

    # the state twin's shaped reward (+100 at the flag) would beat every sparse pixel return
    # and agents that (nearly) never succeed have the lowest R-S (0: their returns never change)
    summary = {ENV_ID: {"ppo-state": row(92.8, 0.01, 1.0), "raif": row(-76.5, 0.18, 0.99),
                        "dreamer": row(-200.0, 0.0, 0.0), "ppo": row(-199.6, 0.05, 0.01)}}  # fmt: skip
    summary[ENV_ID]["ppo-state"]["wall_time_s"] = 40.0
    lines = format_table2(summary, load_paper_table()).splitlines()
    agents = [line.split(" | ")[0] for line in lines if line.startswith("| ") and "(paper)" not in line]
    assert agents[1:] == ["| R-AIF", "| DreamerV3-style", "| PPO", "| PPO (state)"], "the upper bound last"
    raif = next(line for line in lines if line.startswith("| R-AIF |"))
    state = next(line for line in lines if line.startswith("| PPO (state) |"))
    assert "**-76.5 ± 0.0**" in raif and "**0.18 ± 0.00**" in raif and "**0.99 ± 0.00**" in raif
    assert all("**" not in line for line in lines if line.startswith(("| DreamerV3-style |", "| PPO |")))
    assert "(92.8 ± 0.0)" in state and "(0.01 ± 0.00)" in state and "**" not in state
    assert state.endswith("| 0.7 |"), "minutes of a run under a minute"
    assert any("not comparable with the pixel rows" in line for line in lines)


def test_a_task_beyond_the_papers_table_is_headed_by_its_env_id_once():
    row = {"acr_mean": -417.6, "acr_std": 0.0, "rs_mean": 0.83, "rs_std": 0.0, "sr_mean": 0.26, "sr_std": 0.0,
           "env_steps": 9_920, "seeds": 1, "first_step_sr_0.9": None, "sr_0.9_seeds": 0}  # fmt: skip
    paper = load_paper_table()
    beyond = "sb3_raif/MetaWorld-button-press-wall-v0"
    assert beyond not in paper["results"]
    lines = format_table2({beyond: {"raif": row}, "sb3_raif/MetaWorld-reach-v0": {"raif": row}}, paper)
    headings = [line for line in lines.splitlines() if line.startswith("### ")]
    assert headings == [f"### `{beyond}`", "### M Reach (`sb3_raif/MetaWorld-reach-v0`)"]


def test_first_step_reaching_needs_a_full_window():
    success = np.array([0] * 50 + [1] * 150, bool)
    episodes = {"success": success, "env_steps": np.arange(1, 201) * 10}
    # the 100-episode rate first reaches 0.9 at episode index 139 (90 of episodes 40..139)
    assert first_step_reaching(episodes, 0.9, 100) == 1400.0
    assert first_step_reaching({"success": success[:99], "env_steps": np.arange(99)}, 0.9, 100) is None
    assert first_step_reaching({"success": np.zeros(200, bool), "env_steps": np.arange(200)}, 0.9) is None


def test_episodes_until_keeps_the_episodes_that_ended_by_the_budget():
    episodes = {"success": np.array([0, 1, 1, 0], bool), "env_steps": np.array([90, 200, 201, 350])}
    cut = episodes_until(episodes, 200)  # an episode ending exactly at the budget counts
    assert cut["env_steps"].tolist() == [90, 200] and cut["success"].tolist() == [False, True]
    assert episodes_until(episodes, None) is episodes
    assert len(episodes_until(episodes, 50)["success"]) == 0


def test_the_mean_curve_holds_a_seed_that_ended_earlier_at_its_last_value():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_raif.zoo.report import plot_band

    # Seed A ends at 0.2 after step 50; seed B goes on to step 100 at 1.0. Past step 50 the mean is
    # of both seeds (A held at 0.2), not B's curve alone.
    a = (np.array([10.0, 50.0]), np.array([0.0, 0.2]))
    b = (np.array([10.0, 100.0]), np.array([0.0, 1.0]))
    fig, ax = plt.subplots()
    plot_band(ax, [a, b], "agent", points=10)
    x, mean = ax.lines[0].get_data()
    plt.close(fig)
    assert x[-1] == 100.0
    assert mean[-1] == pytest.approx(0.6)
    assert mean[0] == pytest.approx(0.0)


def test_cli_refuses_an_unknown_algorithm(capsys):
    assert benchmark_main(["--algos", "nope", "--envs", ENV_ID, "--steps", "10", "--out", "x"]) == 2
    assert "no hyperparameter file for 'nope'" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, match",
    [
        (
            ["--envs", "sb3_raif/PixelMountainCar-v9"],
            r"unknown env id 'sb3_raif/PixelMountainCar-v9'; did you mean",
        ),
        (
            ["--envs", "sb3_raif/PixelMountainCar-State-v0"],
            r"raif\.yml has no block for sb3_raif/PixelMountainCar-St",
        ),
        (["--seeds", "0"], r"--seeds must be >= 1"),
        (["-params", "batch_size"], r"-params 'batch_size': expected \[algo\.\]key:value"),
        (
            ["-params", "batch_size:1/0"],
            r"'1/0' is not a Python expression that evaluates \(ZeroDivisionError",
        ),
        (["-params", "sacc.batch_size:4"], r"'sacc' is not among --algos raif"),
    ],
)
def test_cli_checks_envs_blocks_seeds_and_params_before_ray_starts(argv, match, capsys, monkeypatch):
    import sb3_raif.benchmark as benchmark

    monkeypatch.setattr(benchmark, "run_benchmark", lambda *a, **k: pytest.fail("Ray must not start"))
    base = ["--algos", "raif", "--envs", ENV_ID, "--steps", "10", "--out", "x", "--seeds", "1"]
    args = base + argv  # argparse keeps the last of a repeated option
    assert benchmark_main(args) == 2
    assert re.search(match, capsys.readouterr().err)


def _zoo_run(root, algo, seed, config, rows, env_id=ENV_ID):
    """An rl-zoo3 run folder as the benchmark leaves it: Monitor CSV, args.yml, config.yml, done.json."""
    import yaml

    folder = root / algo / f"{env_id.replace('/', '-')}_{seed + 1}"
    (folder / "cfg").mkdir(parents=True)
    (folder / "cfg" / "args.yml").write_text(yaml.dump({"env": env_id, "seed": seed}))
    (folder / "cfg" / "config.yml").write_text(yaml.dump(config))
    (folder / DONE_FILE).write_text("{}")
    _monitor_csv(folder / "0.monitor.csv", ["r", "l", "t", "is_success", "episode_success"], rows)


def test_ablations_are_agents_of_their_own_across_folders(tmp_path, capsys):
    from sb3_raif.report import main as report_main

    solved = [(-60.0, 60, float(t), True, True) for t in range(120)]
    failed = [(-200.0, 200, float(t), False, False) for t in range(120)]
    _zoo_run(tmp_path / "full", "raif", 0, {"preset": "tiny"}, solved)
    _zoo_run(tmp_path / "full", "dreamer", 0, {"preset": "tiny"}, failed)
    _zoo_run(tmp_path / "no_ig", "raif", 0, {"preset": "tiny", "use_ig": False}, failed)
    _zoo_run(tmp_path / "no_two", "raif", 0, {"use_positive_buffer": False, "use_crspp": False}, failed)
    assert find_runs(tmp_path / "no_two")[0].ablated == ("crspp", "positive_buffer")
    _zoo_run(tmp_path / "sac", "sac", 0, {"use_sde": False}, failed)  # off by default: no ablation
    assert find_runs(tmp_path / "sac")[0].ablated == ()
    folders = [tmp_path / "full", tmp_path / "no_ig", tmp_path / "no_two"]
    summary = write_report(folders, tmp_path / "report")[ENV_ID]
    assert list(summary) == ["dreamer", "raif", "raif-no-ig", "raif-no-crspp-no-positive_buffer"]
    assert summary["raif"]["sr_mean"] == 1.0 and summary["raif-no-ig"]["sr_mean"] == 0.0
    table = (tmp_path / "report" / "table.md").read_text()
    assert "| R-AIF without IG | -200.0 ± 0.0 |" in table
    assert "| R-AIF without CRSPP, positive buffer M+ |" in table
    assert "| R-AIF | **-60.0 ± 0.0** |" in table
    assert "Fewer than" not in table
    write_report(folders[:1], tmp_path / "w150", window=150)  # 120 episodes a run
    short = "Fewer than 150 episodes (the metrics are over all of them): DreamerV3-style 120, R-AIF 120."
    assert short in (tmp_path / "w150" / "table.md").read_text()
    only = write_report(folders, tmp_path / "only", agents=["raif", "raif-no-ig"])[ENV_ID]
    assert list(only) == ["raif", "raif-no-ig"]
    with pytest.raises(ValueError, match=r"no run of sac under .*its agents: dreamer, raif, raif-no-crspp"):
        write_report(folders, tmp_path / "none", agents=["raif", "sac"])

    # the CLI: every folder together; a run given twice, or folders mixed with CSVs, is refused
    assert report_main([*map(str, folders), "--out", str(tmp_path / "cli")]) == 0
    assert "R-AIF without IG" in capsys.readouterr().out
    assert (
        report_main([*map(str, folders), "--agents", "raif, dreamer", "--out", str(tmp_path / "cli2")]) == 0
    )
    assert "without" not in capsys.readouterr().out
    assert report_main([*map(str, folders), "--agents", "nope", "--out", str(tmp_path / "cli3")]) == 2
    assert "no run of nope" in capsys.readouterr().err
    assert report_main([str(folders[1]), str(folders[1]), "--out", str(tmp_path / "x")]) == 2
    assert f"R-AIF without IG on {ENV_ID} seed 0 is in two folders" in capsys.readouterr().err
    csv_file = next((tmp_path / "full").rglob("*.monitor.csv"))
    assert report_main([str(tmp_path / "full"), str(csv_file), "--out", str(tmp_path / "y")]) == 2
    assert "not both" in capsys.readouterr().err


def test_a_report_with_nothing_to_report_is_an_error(tmp_path, capsys):
    from sb3_raif.report import main as report_main

    _zoo_run(
        tmp_path / "runs",
        "raif",
        0,
        {"preset": "tiny"},
        [(-60.0, 60, float(t), True, True) for t in range(5)],
    )
    with pytest.raises(ValueError, match=r"no episode of any run under .* had ended by env step 50"):
        write_report(tmp_path / "runs", tmp_path / "report", until_step=50)
    assert not (tmp_path / "report").exists()
    with pytest.raises(ValueError, match="until_step must be a positive number"):
        write_report(tmp_path / "runs", tmp_path / "report", until_step=0)
    assert report_main([str(tmp_path / "runs"), "--label", "a", "--out", str(tmp_path / "cli")]) == 2
    assert "--label names groups of run directories" in capsys.readouterr().err


def test_a_run_logs_to_tensorboard_in_a_folder_of_its_own_and_goes_on_there(seed_data):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out, tb = seed_data / "logs", seed_data / "tb"
    # 200-step episodes: SB3 writes its scalars at the ends of episodes (log_interval)
    run("raif", ENV_ID, 0, 810, out, hyperparams=DEBUG, checkpoint_freq=1000, tensorboard_log=tb)
    run("raif", ENV_ID, 0, 830, out, hyperparams=DEBUG, checkpoint_freq=1000, tensorboard_log=tb)
    series = run_dir(tb, "raif", ENV_ID, 0)
    assert [p.name for p in series.iterdir()] == ["RAIF_1"], "the carried-on run continued its series"
    events = EventAccumulator(str(series / "RAIF_1"), size_guidance={"scalars": 0})
    events.Reload()
    tags = events.Tags()["scalars"]
    assert "rollout/ep_rew_mean" in tags and any(tag.startswith("train/") for tag in tags)
    steps = [event.step for event in events.Scalars("rollout/ep_rew_mean")]
    assert steps == sorted(steps) and steps[0] > 0 and steps[-1] <= 830
