"""benchmarks/alternating.py: settings parsed, built in one process, their updates timed in turn."""

from __future__ import annotations

import json
import re

import pytest

SCRIPT = "benchmarks/alternating.py"


def test_a_setting_is_a_label_and_literal_values_split_into_raif_preset_and_policy_arguments(load_script):
    bench = load_script(SCRIPT)
    label, values = bench.parse_setting("8 x 64, mode: batch_size=8 acting_latent='mode' kl_dyn=0.4")
    assert label == "8 x 64, mode" and values == {"batch_size": 8, "acting_latent": "mode", "kl_dyn": 0.4}
    assert bench.split_arguments(values) == {
        "batch_size": 8, "preset_kwargs": {"kl_dyn": 0.4}, "policy_kwargs": {"acting_latent": "mode"},
    }  # fmt: skip


@pytest.mark.parametrize("text", ["batch_size=8", ": batch_size=8", "b: batch_size", "b: batch_size=eight"])
def test_a_bad_setting_says_what_was_expected(text, load_script):
    with pytest.raises(ValueError, match=r"setting|LABEL: KEY=VALUE"):
        load_script(SCRIPT).parse_setting(text)


def test_the_settings_alternate_and_the_table_gives_ratios_to_the_first(capsys, tmp_path, load_script):
    bench = load_script(SCRIPT)
    out_json = tmp_path / "times.json"
    bench.main(
        ["a: batch_size=2", "b: batch_size=4 preference_decoder=False", "--preset", "debug",
         "--repeats", "2", "--warmup", "0", "--fill", "64", "--json", str(out_json)]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert re.search(r"\| a \| 2 x 8 \| [\d,]+ \| 1\.00 \| [\d,]+ \| 1\.00 \|", out)
    assert re.search(r"\| b \| 4 x 8 \| [\d,]+ \| [\d.]+ \| [\d,]+ \| [\d.]+ \|", out)
    rows = json.loads(out_json.read_text())
    assert [len(r["seconds"]) for r in rows] == [2, 2] and all(s > 0 for r in rows for s in r["seconds"])


def test_the_script_refuses_a_bad_setting_with_a_usage_error(capsys, load_script):
    with pytest.raises(SystemExit):
        load_script(SCRIPT).main(["no colon here"])
    assert "LABEL: KEY=VALUE" in capsys.readouterr().err
