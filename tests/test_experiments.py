"""The probe scripts of ``experiments/`` (their notes pages under ``docs/notes/``): each runs on the
committed data or on a small trained agent, and none reaches into a private name of the package."""

import ast
import re
from pathlib import Path

import numpy as np
import pytest

from sb3_raif import RAIF

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((ROOT / "experiments").rglob("*.py"))
ENV_ID = "sb3_raif/PixelMountainCar-v0"
DATA = "sb3_raif/mountain-car-expert-v0"
FAST = dict(preset="debug", batch_size=4, sequence_length=8, learning_starts=64, buffer_size=3_000, seed=0)


def _script(name: str) -> str:
    return f"experiments/mountain_car/{name}.py"


def _private_names(path: Path) -> list[str]:
    """Attributes and imported names of ``path`` that start with one underscore."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Attribute):
            names = [node.attr]
        elif isinstance(node, ast.ImportFrom):
            names = [alias.name for alias in node.names] + (node.module or "").split(".")
        private = [n for n in names if n.startswith("_") and not n.startswith("__")]
        found += [f"{path.name}:{node.lineno}: {n}" for n in private]
    return found


def _table_rows(text: str) -> list[list[str]]:
    """The body rows of every Markdown table in ``text``, split into cells."""
    rows = [line.strip("|").split("|") for line in text.splitlines() if line.startswith("| ")]
    return [[cell.strip() for cell in row] for row in rows if not set(row[0].strip()) <= {"-"}]


def test_there_are_scripts_and_none_touches_a_private_name():
    assert {p.stem for p in SCRIPTS} >= {
        "every_run",
        "critic_fit",
        "plateau",
        "actor_std",
        "latent_draw",
        "goal_position",
    }
    assert [hit for path in SCRIPTS for hit in _private_names(path)] == []


def test_private_name_check_catches_one(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("from sb3_raif.diagnostics.figures import _hidden\nmodel.policy._objective_fn(None)\n")
    assert _private_names(probe) == ["probe.py:1: _hidden", "probe.py:2: _objective_fn"]


def test_every_run_reproduces_the_committed_table(load_script):
    every_run = load_script(_script("every_run"))
    committed = (ROOT / "docs" / "results" / "mountain_car" / "every_run.md").read_text()
    table = every_run.table()
    assert table in committed
    # One row per setting with logs; the earlier defaults ran on four seeds, three meeting the goal.
    assert "| the earlier defaults (before the authors' five choices) |" in table
    assert len(table.splitlines()) >= 2 + 10


@pytest.fixture(scope="module")
def small_agent(tmp_path_factory, mountain_car_seed_data):
    """A debug-sized RAIF after a few updates on pixel mountain car, saved with its replay buffer."""
    folder = tmp_path_factory.mktemp("agent")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MINARI_DATASETS_PATH", str(mountain_car_seed_data))
        model = RAIF("MultiCamPolicy", ENV_ID, expert_data=DATA, **FAST)
        model.learn(80)
    model.save(folder / "model.zip")
    model.save_replay_buffer(folder / "buffer.pkl")
    return str(folder / "model.zip"), str(folder / "buffer.pkl")


def test_plateau_plays_resets_and_reads_g_along_held_episodes(small_agent, capsys, load_script):
    load_script(_script("plateau")).main(small_agent[0], resets=2, marks=([3, 6], [3]))
    out = capsys.readouterr().out
    assert re.search(r"### mode: [0-2]/2 solved", out) and re.search(r"### sampled: [0-2]/2 solved", out)
    rows = _table_rows(out)
    episodes = [r for r in rows if len(r) == 6 and r[0] != "start x"]
    assert len(episodes) == 4
    assert all(-0.6 <= float(r[0]) <= -0.4 for r in episodes)  # mountain car's start range
    returns = [r for r in rows if len(r) == 11 and r[0] != "after step"]
    assert [r[0] for r in returns] == ["3", "6", "3"]
    assert all(float(r[1]) < -0.585 for r in returns[:2]) and float(returns[2][1]) > -0.5


def test_actor_std_reads_the_actor_along_mode_episodes(small_agent, capsys, load_script):
    load_script(_script("actor_std")).main([small_agent[0]], n=2)
    (row,) = [r for r in _table_rows(capsys.readouterr().out) if r[0] != "model"]
    std, _mean, first_std, p_right = (float(c) for c in row[1:])
    assert 0.0 < std <= 1.0 and 0.0 < first_std <= 1.0  # the actor's std bounds
    assert 0.0 <= p_right <= 1.0


def test_latent_draw_counts_every_combination(small_agent, capsys, load_script):
    latent_draw = load_script(_script("latent_draw"))
    latent_draw.main([small_agent[0], "--resets", "2"])
    draws, spread = [r for r in _table_rows(capsys.readouterr().out) if r[0] != "model"]
    assert len(draws) == 1 + len(latent_draw.COMBINATIONS)
    assert all(0 <= int(cell.split()[0]) <= 2 for cell in draws[1:])
    entropy, of_uniform = (float(x) for x in spread[1].split(" of "))
    assert 0.0 <= entropy <= of_uniform + 1e-6


def test_critic_fit_trains_fresh_critics_on_replayed_returns(small_agent, capsys, load_script):
    critic_fit = load_script(_script("critic_fit"))
    critic_fit.main(*small_agent, steps=(0, 1, 3))
    rows = [r for r in _table_rows(capsys.readouterr().out) if r[0] != "critic"]
    assert [(r[0], float(r[1])) for r in rows] == critic_fit.RUNS
    for row in rows:
        for cell in row[2:]:
            _mean, rmse, corr = (float(x) for x in cell.split(" / "))
            assert rmse >= 0.0 and -1.0 <= corr <= 1.0


def test_goal_index_finds_the_car_where_the_last_frame_has_it(load_script):
    goal_position = load_script(_script("goal_position"))
    T, H, W = 8, 16, 16
    frames = np.full((T, H, W, 3), 20, np.uint8)
    for t in range(T):  # a 2 x 2 white car driving right along row 10, at the right edge at the end
        frames[t, 10:12, 2 * t : 2 * t + 2] = 255
    at_goal = np.repeat(frames[-1:], T, axis=0)
    index = goal_position.goal_index(frames, at_goal, steps=T // 2)
    assert index == {"goal": pytest.approx(1.0), "frames": 0.0, "elsewhere": 0.0, "pixels": 4.0}
    faint = (0.5 * at_goal + 0.5 * 20).astype(np.uint8)
    assert goal_position.goal_index(frames, faint, T // 2)["goal"] == pytest.approx(0.5, abs=0.01)
    empty = np.full_like(frames, 20)
    assert goal_position.goal_index(frames, empty, T // 2)["goal"] == 0.0
    mirrored = at_goal[:, :, ::-1]
    assert goal_position.goal_index(frames, mirrored, T // 2)["elsewhere"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="no car to look for"):
        goal_position.goal_index(empty, empty, T // 2)


def test_goal_position_reads_saved_agents(small_agent, capsys, load_script):
    load_script(_script("goal_position")).main([small_agent[0]], resets=1)
    (row,) = [r for r in _table_rows(capsys.readouterr().out) if r[0] != "model"]
    solved = int(row[1].split()[0])
    assert row[1].endswith("of 1") and (solved == 0 or 0.0 <= float(row[2]) <= 1.0)


def test_replay_labels_counts_the_rows_and_labels_of_m_and_m_plus(small_agent, capsys, load_script):
    replay_labels = load_script("experiments/robot/replay_labels.py")
    replay_labels.main(*small_agent)
    out = capsys.readouterr().out
    rows = {r[0]: r for r in _table_rows(out) if r[0] in ("M", "M+")}
    assert set(rows) == {"M", "M+"}
    model = RAIF.load(small_agent[0], device="cpu")
    model.load_replay_buffer(small_agent[1])
    assert int(rows["M"][1]) == model.replay_buffer.size()
    assert int(rows["M+"][1]) == model.replay_buffer.positive.size()
    # The seed data are the expert's solved episodes: M+ holds them, every M+ row but the resets is theirs.
    assert int(rows["M"][2]) >= int(rows["M+"][2]) >= 1
    assert float(rows["M+"][3].rstrip(" %")) > 90 and float(rows["M"][3].rstrip(" %")) > 0
    shares = [float(cell.rstrip(" %")) for row in rows.values() for cell in row[3:8] if cell.endswith("%")]
    assert all(0 <= s <= 100 for s in shares)
    assert re.search(r"The agent's own episodes in M: \d+, \d+ of them with a success step", out)


def test_replay_labels_splits_a_buffer_into_its_episodes(load_script):
    episodes = load_script("experiments/robot/replay_labels.py").episodes
    is_first = np.array([1, 0, 0, 1, 0, 1, 0, 0, 0], bool)
    assert episodes(is_first, 9) == [slice(0, 3), slice(3, 5), slice(5, 9)]
    assert episodes(is_first, 4) == [slice(0, 3), slice(3, 4)]


REACH = "sb3_raif/MetaWorld-reach-v0"


@pytest.fixture(scope="module")
def reach_model(tmp_path_factory) -> str:
    """An untrained debug-sized RAIF on Meta-World reach, saved (progress.py's input)."""
    path = tmp_path_factory.mktemp("reach") / "model.zip"
    RAIF("MultiCamPolicy", REACH, preset="debug", buffer_size=1_000, seed=0).save(path)
    return str(path)


def test_metaworld_progress_measures_agent_random_and_expert(reach_model, capsys, load_script):
    progress = load_script("experiments/robot/progress.py")
    progress.main([reach_model, "--env", REACH, "--episodes", "1"])
    rows = {r[0]: r for r in _table_rows(capsys.readouterr().out) if r[0] != "policy"}
    assert list(rows) == ["agent, mode", "agent, sampled", "random", "scripted expert"]
    assert rows["scripted expert"][1] == "1 of 1"  # Meta-World's own policy solves reach
    for row in rows.values():
        closest, near, left, best = (float(c) for c in row[2:])
        assert closest >= 0 and 0 <= near <= 1 and left >= 0 and 0 <= best <= 10
    assert float(rows["scripted expert"][5]) > float(rows["random"][5])


def test_metaworld_progress_plays_only_the_policies_asked_and_repeats_a_sampled_row(
    reach_model, capsys, load_script
):
    progress = load_script("experiments/robot/progress.py")
    args = [reach_model, "--env", REACH, "--episodes", "1", "--policies", "sampled"]
    progress.main([*args, "--first-seed", "20010"])
    first = capsys.readouterr().out
    assert "1 new resets (seeds 20,010-20,010)" in first
    assert [r[0] for r in _table_rows(first) if r[0] != "policy"] == ["agent, sampled"]
    progress.main([*args, "--first-seed", "20010"])
    assert capsys.readouterr().out == first
    with pytest.raises(SystemExit):
        progress.main([*args, "--episodes", "0"])
    assert "--episodes must be at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        progress.main([*args, "--max-steps", "0"])
    assert "--max-steps must be at least 1" in capsys.readouterr().err


def test_progress_refuses_a_suite_without_measures(small_agent, load_script):
    progress = load_script("experiments/robot/progress.py")
    with pytest.raises(ValueError, match="has no progress measures here"):
        progress.table(RAIF.load(small_agent[0], device="cpu"), ENV_ID, 1)


def test_door_progress_measures_the_handle_lever_and_hinge(tmp_path, capsys, load_script):
    door = "sb3_raif/Robosuite-Door-v0"
    model = tmp_path / "door.zip"
    RAIF("MultiCamPolicy", door, preset="debug", buffer_size=1_000, seed=0).save(model)
    progress = load_script("experiments/robot/progress.py")
    args = ["--episodes", "1", "--policies", "mode", "expert", "--max-steps", "120"]
    progress.main([str(model), "--env", door, *args])  # the expert opens it in 77-93 steps
    out = capsys.readouterr().out
    assert "1 new resets (seeds 20,000-20,000), cut at 120 agent steps" in out
    assert "| closest hand to handle (m) | widest lever (rad) | widest door (rad) |" in out
    rows = {r[0]: r for r in _table_rows(out) if r[0] != "policy"}
    assert list(rows) == ["agent, mode", "scripted expert"]
    closest, lever, hinge = (float(c) for c in rows["scripted expert"][2:])
    # robosuite's success: the door past 0.3 rad
    assert rows["scripted expert"][1] == "1 of 1" and hinge > 0.3
    assert closest < 0.05 and lever > 1.0  # it reached the handle and pressed the lever to open the latch
    agent_closest, _, agent_hinge = (float(c) for c in rows["agent, mode"][2:])
    assert agent_closest > closest and agent_hinge < 0.3  # an untrained agent opens nothing


def test_robosuite_measures_read_the_state_parts(load_script):
    from sb3_raif.envs.robosuite import STATE_PARTS, STATE_SHAPES

    progress = load_script("experiments/robot/progress.py")

    def state(task: str, **parts) -> dict:
        flat = np.zeros(STATE_SHAPES[task], np.float32)
        for name, value in parts.items():
            flat[STATE_PARTS[task][name]] = value
        return {"state": flat}

    steps = [
        state("Door", eef=[0.0, 0.0, 1.0], handle=[0.0, 0.3, 1.0], lever=0.2, hinge=0.0),
        state("Door", eef=[0.0, 0.2, 1.0], handle=[0.0, 0.3, 1.0], lever=1.1, hinge=0.35),
        state("Door", eef=[0.0, 0.0, 1.0], handle=[0.0, 0.3, 1.0], lever=0.5, hinge=0.1),
    ]
    assert np.allclose(progress.door_measures(steps), (0.1, 1.1, 0.35))
    steps = [
        state("Lift", eef=[0.0, 0.0, 1.0], cube=[0.3, 0.0, 0.82]),
        state("Lift", eef=[0.3, 0.0, 0.9], cube=[0.3, 0.0, 0.87]),
    ]
    assert np.allclose(progress.lift_measures(steps), (0.03, 0.05))
    assert STATE_PARTS["Door"]["eef"] == STATE_PARTS["Lift"]["eef"]  # both tasks' proprio-state comes first


def test_scalars_writes_one_row_per_step_and_leaves_missing_tags_empty(tmp_path, load_script):
    import io

    from stable_baselines3.common.logger import configure

    logger = configure(str(tmp_path), ["tensorboard"])
    logger.record("world_model/loss", 2.5)
    logger.dump(step=16)
    logger.record("world_model/loss", 1.25)
    logger.record("behavior/value", -0.5)
    logger.dump(step=32)
    logger.close()
    out = io.StringIO()
    load_script("experiments/robot/scalars.py").write_csv(tmp_path, out)
    assert out.getvalue().splitlines() == ["step,behavior/value,world_model/loss", "16,,2.5", "32,-0.5,1.25"]


def test_scalars_says_where_it_found_no_events(tmp_path, load_script):
    with pytest.raises(FileNotFoundError, match="no TensorBoard event files"):
        load_script("experiments/robot/scalars.py").scalars(tmp_path)
