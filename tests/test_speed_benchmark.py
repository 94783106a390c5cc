"""benchmarks/speed.py runs end to end and prints its summary line (numbers are not checked)."""

from __future__ import annotations

import json
import re

import pytest

SCRIPT = "benchmarks/speed.py"


def test_median_row_takes_the_median_of_every_number(load_script):
    speed = load_script(SCRIPT)
    rows = [dict(config="fast", update_ms=v, act_ms=2 * v, batch=4) for v in (3.0, 1.0, 2.0)]
    row = speed._median_row(rows)
    assert row["update_ms"] == 2.0 and row["act_ms"] == 4.0 and row["batch"] == 4
    assert row["runs"] == rows


def test_seconds_per_step_adds_the_env_acting_and_the_update_share(load_script):
    # 16 x 64 rows per update at 64 rows per env step: one update every 16 env steps
    row = dict(train_ratio=64, batch=16, seq=64, env_ms=2.0, act_ms=3.0, update_ms=1600.0)
    assert load_script(SCRIPT).seconds_per_step(row) == (2.0 + 3.0 + 100.0) / 1000.0


def test_speed_script_prints_both_configurations_and_the_summary(capsys, tmp_path, load_script):
    speed = load_script(SCRIPT)
    out_json = tmp_path / "speed.json"
    argv = [
        "--presets",
        "debug",
        "--rounds",
        "1",
        "--no-compile",
        "--batch-size",
        "3",
        "--policy-kwargs",
        "preference_decoder=True",
        "preference_decoder_stride=2",
        "--json",
        str(out_json),
        "--env",
        "sb3_raif/PixelMountainCar-v0",
    ]
    speed.main(argv)
    out = capsys.readouterr().out
    # --batch-size replaces the debug preset's 4 sequences per update
    assert re.search(r"debug\s+baseline\s+3 x 8", out)
    assert re.search(r"debug\s+fast\s+3 x 8", out)
    last = out.strip().splitlines()[-1]
    pattern = (
        r"speed preset=debug baseline_ms=[\d.]+ fast_ms=[\d.]+ speedup=[\d.]+ act_ms=[\d.]+ env_ms=[\d.]+ "
        r"s_per_step=[\d.]+ fast_config=fast"
    )
    assert re.fullmatch(pattern, last)
    rows = json.loads(out_json.read_text())
    assert {r["env_id"] for r in rows} == {"sb3_raif/PixelMountainCar-v0"}  # --env reaches the children
    assert all(r["env_ms"] > 0 for r in rows)
    assert "policy_kwargs {'preference_decoder': True, 'preference_decoder_stride': 2}" in out


@pytest.mark.parametrize("pair", ["preference_decoder", "2=True", "stride=four"])
def test_speed_script_names_a_bad_policy_argument(pair, capsys, load_script):
    speed = load_script(SCRIPT)
    with pytest.raises(SystemExit):
        speed.main(["--presets", "debug", "--policy-kwargs", pair])
    assert "--policy-kwargs" in capsys.readouterr().err


def test_speed_script_rejects_an_unknown_configuration(load_script):
    speed = load_script(SCRIPT)
    with pytest.raises(SystemExit):
        speed.main(["--_child", "turbo", "--presets", "debug"])
