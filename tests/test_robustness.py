"""The robustness protocol: the fraction of seeds that reach a goal within a budget."""

import json

import pytest
import yaml

from sb3_raif.report import main as report_main
from sb3_raif.zoo.robustness import format_protocol, protocol
from sb3_raif.zoo.runner import DONE_FILE

ENV_ID = "sb3_raif/PixelMountainCar-v0"


def _run(root, seed, successes, length=100, done=None, algo="raif", config=None):
    """A finished rl-zoo3 run folder whose episodes (``length`` steps each) succeed as listed."""
    folder = root / algo / f"{ENV_ID.replace('/', '-')}_{seed + 1}"
    (folder / "cfg").mkdir(parents=True)
    (folder / "cfg" / "args.yml").write_text(yaml.dump({"env": ENV_ID, "seed": seed}))
    (folder / "cfg" / "config.yml").write_text(yaml.dump(config or {"preset": "tiny"}))
    (folder / DONE_FILE).write_text(json.dumps(done if done is not None else {}))
    rows = "\n".join(f"{-length},{length},{i}.0,{int(s)},{int(s)}" for i, s in enumerate(successes))
    header = '#{"t_start": 0.0, "env_id": "x"}\nr,l,t,is_success,episode_success\n'
    (folder / "0.monitor.csv").write_text(header + rows + "\n")


def _done(path, minutes, cpu="AMD EPYC", **machine):
    machine = {"cpu_model": cpu, **machine}
    return {"compute_path": path, "wall_time_s": 60.0 * minutes, "machine": machine}


def test_fraction_median_and_range_of_the_seeds_that_reach_the_goal(tmp_path):
    # 100-step episodes: episode k ends at env step 100 (k + 1); budget 15,000 = 150 episodes
    early = [False] * 20 + [True] * 180  # window of 100 reaches 0.9 at episode 109: step 11,000
    late = [False] * 40 + [True] * 160  # 0.9 at episode 129: step 13,000
    never = [False, True] * 100  # 0.5 throughout
    after = [False] * 140 + [True] * 60  # reaches 0.9 only past the budget
    _run(tmp_path, 0, early, done=_done("float32", 40))
    _run(tmp_path, 1, late, done=_done("float32", 50))
    # recorded with the CPU's family and ISA, as runs are now
    _run(tmp_path, 2, never, done=_done("float32", 46, cpu_family_model="25/1", cpu_isa="AVX2"))
    _run(tmp_path, 3, after, done=_done("bf16", 20, cpu="Intel Xeon"))
    groups = protocol([tmp_path], budget=15_000)
    assert list(groups) == [("raif", ENV_ID, "bf16"), ("raif", ENV_ID, "float32")]
    f32 = groups[("raif", ENV_ID, "float32")]
    assert [r.first_step for r in f32] == [11_000.0, 13_000.0, None]
    assert f32[2].success_rate == pytest.approx(0.5)
    bf16 = groups[("raif", ENV_ID, "bf16")][0]
    assert bf16.first_step is None and bf16.success_rate == pytest.approx(0.1), "only episodes by the budget"
    table = format_protocol(groups, 15_000)
    cpus = "AMD EPYC; AMD EPYC (family 25 model 1, AVX2)"
    row = f"| raif | {ENV_ID} | float32 | 2 of 3 (67%) | 13,000 | 11,000 - 13,000 | 46 | {cpus} |"
    assert row in table
    assert f"| raif | {ENV_ID} | bf16 | 0 of 1 (0%) | not reached | - | 20 | Intel Xeon |" in table
    assert "| 2 | not reached (0.50) | 46 |" in table


def test_half_or_more_missing_means_the_median_is_not_reached(tmp_path):
    _run(tmp_path, 0, [True] * 120)
    _run(tmp_path, 1, [False] * 120)
    table = format_protocol(protocol([tmp_path], budget=20_000), 20_000)
    assert "| unknown | 1 of 2 (50%) | not reached | 10,000 - 10,000 | - | not recorded |" in table


def test_unfinished_runs_other_envs_and_agents_are_left_out(tmp_path):
    _run(tmp_path, 0, [True] * 120)
    _run(tmp_path, 1, [True] * 120, algo="dreamer")
    _run(tmp_path, 2, [True] * 120, config={"use_ig": False})
    (tmp_path / "raif" / f"{ENV_ID.replace('/', '-')}_1" / DONE_FILE).unlink()  # seed 0: in progress
    groups = protocol([tmp_path], budget=20_000)
    assert sorted(key[0] for key in groups) == ["dreamer", "raif-no-ig"]
    assert list(protocol([tmp_path], 20_000, agents=["raif-no-ig"])) == [("raif-no-ig", ENV_ID, "unknown")]
    with pytest.raises(ValueError, match="no finished run"):
        protocol([tmp_path], 20_000, env_id="sb3_raif/MetaWorld-reach-v0")


def test_cli(tmp_path, capsys):
    _run(tmp_path / "logs", 0, [True] * 120, done=_done("float32", 30))
    out = tmp_path / "protocol.md"
    assert report_main(["robustness", str(tmp_path / "logs"), "--budget", "12000", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "within 12,000 env steps" in printed and out.read_text() == printed
    assert report_main(["robustness", str(tmp_path / "missing")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        report_main(["robustness", str(tmp_path / "logs"), "--goal", "1.5"])


def test_a_run_shorter_than_a_budget_is_judged_only_where_it_ran(tmp_path, capsys):
    # 100-step episodes; runs of 150 episodes (15,000 env steps)
    early = [False] * 20 + [True] * 130  # 0.9 at step 11,000
    later = [False] * 45 + [True] * 105  # 0.9 at step 13,500
    done = {**_done("bf16", 40), "num_timesteps": 15_000}
    _run(tmp_path, 0, early, done=done)
    _run(tmp_path, 1, later, done=done)
    _run(tmp_path, 2, later[:100], done={**done, "num_timesteps": 10_000})  # stopped at 10,000
    at = {b: format_protocol(protocol([tmp_path], budget=b), b) for b in (10_000, 15_000)}
    assert f"| raif | {ENV_ID} | bf16 | 0 of 3 (0%) | not reached | - |" in at[10_000]
    assert "| 2 | not reached (0.55) |" in at[10_000]  # it ran to 10,000: judged there
    assert "| 2 of 2 (100%); 1 not run to 15,000 | 12,250 | 11,000 - 13,500 |" in at[15_000]
    assert "| 2 | ran 10,000 steps (0.55) |" in at[15_000]
    assert report_main(["robustness", str(tmp_path), "--budget", "10000", "15000"]) == 0
    printed = capsys.readouterr().out
    assert "within 10,000 env steps" in printed and "within 15,000 env steps" in printed


def test_a_run_carried_on_past_a_budget_reports_the_minutes_up_to_it(tmp_path):
    _run(tmp_path, 0, [False] * 20 + [True] * 130, done={**_done("bf16", 15), "wall_time_total_s": 900.0})
    folder = tmp_path / "raif" / f"{ENV_ID.replace('/', '-')}_1"
    (folder / "done_10000_steps.json").write_text(
        json.dumps({"num_timesteps": 10_000, "wall_time_total_s": 600.0})
    )
    minutes = {
        b: protocol([tmp_path], budget=b)[("raif", ENV_ID, "bf16")][0].minutes
        for b in (8_000, 10_000, 15_000)
    }
    assert minutes == {8_000: 10.0, 10_000: 10.0, 15_000: 15.0}
