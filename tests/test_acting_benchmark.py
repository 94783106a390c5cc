"""benchmarks/acting.py: settings built in one process, their acting rounds timed in turn."""

from __future__ import annotations

import json
import re

import pytest

SCRIPT = "benchmarks/acting.py"


def test_frames_are_batches_of_the_envs_observations(load_script):
    batches = load_script(SCRIPT).frames(n_envs=3, count=4, seed=0)
    assert len(batches) == 4 and all(b.shape == (3, 64, 64, 3) and b.dtype.name == "uint8" for b in batches)
    assert not all((b == batches[0]).all() for b in batches[1:])  # the car moves between frames


def test_the_settings_alternate_and_the_table_gives_ratios_to_the_first(capsys, tmp_path, load_script):
    out_json = tmp_path / "times.json"
    load_script(SCRIPT).main(
        ["sample: acting_latent='sample'", "mode: acting_latent='mode'", "--preset", "debug",
         "--rounds", "2", "--steps", "5", "--warmup", "1", "--n-envs", "2", "--json", str(out_json)]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert re.search(r"\| sample \| 2 \| [\d.]+ \| [\d.]+, [\d.]+ \| [\d.]+ \| 1\.00 \|", out)
    assert re.search(r"\| mode \| 2 \| [\d.]+ \| [\d.]+, [\d.]+ \| [\d.]+ \| [\d.]+ \|", out)
    rows = json.loads(out_json.read_text())
    assert [[len(r) for r in row["rounds"]] for row in rows] == [[5, 5], [5, 5]]
    assert all(t > 0 for row in rows for r in row["rounds"] for t in r)


@pytest.mark.parametrize(
    "args", [["no colon here"], ["a: acting_latent='mode'", "--steps", "5", "--warmup", "5"]]
)
def test_the_script_refuses_bad_arguments_with_a_usage_error(args, capsys, load_script):
    with pytest.raises(SystemExit):
        load_script(SCRIPT).main(args)
    assert re.search(r"LABEL: KEY=VALUE|--warmup", capsys.readouterr().err)
