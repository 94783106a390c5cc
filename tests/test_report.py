"""python -m sb3_raif.report on synthetic per-episode CSVs: table values by hand, grouping, the PNG."""

import csv
import json

import pytest

from sb3_raif.report import collect_runs, main

COLUMNS = ("episode", "return", "length", "success", "env_steps", "env_index", "wall_time")


def write_csv(path, returns, lengths, successes, meta=None):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        steps = 0
        for i, (r, n, s) in enumerate(zip(returns, lengths, successes)):
            steps += n
            writer.writerow([i, r, n, int(s), steps, 0, 0.1 * i])
    if meta is not None:
        path.with_name(path.stem + ".meta.json").write_text(json.dumps(meta))
    return path


@pytest.fixture
def two_seeds(tmp_path):
    # seed 0: C = r + 1 * n = [0, 0] -> M = 0 -> 1, A = 0: R-S = 1;  ACR -7.5, SR 0.5
    # seed 1: C = [0, 1] -> M = 1, A = 0.5: R-S = 0.5;                ACR -10, SR 0.5
    write_csv(tmp_path / "runs" / "algo_a" / "seed0" / "episodes.csv", [-10, -5], [10, 5], [0, 1])
    write_csv(tmp_path / "runs" / "algo_a" / "seed1" / "episodes.csv", [-20, 0], [20, 1], [0, 1])
    return tmp_path


def test_table_values_by_hand_and_png(two_seeds, capsys):
    out = two_seeds / "report"
    assert main([str(two_seeds / "runs" / "algo_a"), "--out", str(out), "--offset", "1.0"]) == 0
    printed = capsys.readouterr().out
    # ACR mean(-7.5, -10) = -8.75, population std 1.25; R-S mean(1, 0.5) = 0.75 +- 0.25; SR 0.5 +- 0.
    assert (
        "| algo_a | -8.75 ± 1.25 | 0.750 ± 0.250 | 0.50 ± 0.00 | 2 | 2 | 18 |" in printed
    )  # env steps: mean(15, 21)
    with open(out / "table.csv", newline="") as f:
        (row,) = list(csv.DictReader(f))
    assert row["group"] == "algo_a" and row["seeds"] == "2"
    assert float(row["acr"]) == pytest.approx(-8.75) and float(row["acr_std"]) == pytest.approx(1.25)
    assert float(row["rs"]) == pytest.approx(0.75) and float(row["rs_std"]) == pytest.approx(0.25)
    assert float(row["sr"]) == pytest.approx(0.5) and float(row["sr_std"]) == 0.0
    png = (out / "learning_curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    assert (out / "table.md").read_text().startswith("| run | ACR | R-S | SR |")


def test_window_uses_the_last_episodes(tmp_path, capsys):
    path = write_csv(tmp_path / "x" / "episodes.csv", [-100, -4, -2], [100, 4, 2], [0, 1, 1])
    # window 2: ACR mean(-4, -2) = -3; SR 1; C = [0, 0, 0] * offset 1 -> R-S 1 (M = 0 -> 1, A = 0).
    assert main([str(path), "--out", str(tmp_path / "r"), "--window", "2", "--offset", "1"]) == 0
    assert "| x | -3.00 ± 0.00 | 1.000 ± 0.000 | 1.00 ± 0.00 | 1 | 3 | 106 |" in capsys.readouterr().out


def test_grouping_labels_and_offset_from_meta(two_seeds, capsys):
    a0 = two_seeds / "runs" / "algo_a" / "seed0" / "episodes.csv"
    b = write_csv(
        two_seeds / "runs" / "algo_b_3" / "episodes.csv", [-2, -2], [2, 2], [1, 1], meta={"offset": 2.0}
    )
    groups = collect_runs([str(a0), str(b)])
    assert list(groups) == ["algo_a", "algo_b"]  # seed folder -> the folder above; "_3" suffix dropped
    assert list(collect_runs([str(a0), str(b)], ["A", "B"])) == ["A", "B"]
    assert (
        list(collect_runs([str(a0), str(b)], ["all"])) == ["all"]
        and len(collect_runs([str(a0), str(b)], ["all"])["all"]) == 2
    )
    assert list(collect_runs([f"mine={b}"])) == ["mine"]
    with pytest.raises(ValueError, match="one label, or one per input"):
        collect_runs([str(a0), str(b), str(a0)], ["x", "y"])
    # algo_b: offset 2 from its meta file: C = -2 + 2 * 2 = 2 each -> M = 2, A = 2, R-S = 0.
    assert main([f"B={b}", "--out", str(two_seeds / "r")]) == 0
    assert "| B | -2.00 ± 0.00 | 0.000 ± 0.000 | 1.00 ± 0.00 | 1 | 2 | 4 |" in capsys.readouterr().out
    # Without an offset anywhere, the report says what to pass.
    assert main([str(a0), "--out", str(two_seeds / "r")]) == 2
    assert "pass --offset" in capsys.readouterr().err


def test_bad_inputs(tmp_path, capsys):
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    assert main([str(tmp_path / "other.csv"), "--out", str(tmp_path / "r")]) == 2
    assert "not an episode CSV" in capsys.readouterr().err
    assert main([str(tmp_path / "missing"), "--out", str(tmp_path / "r")]) == 2
