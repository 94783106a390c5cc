"""The README's first example runs as written, with smaller budgets (seed steps, env steps, preset)."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
# What the test shrinks, each an exact piece of the README's text: the test fails (rather than running
# something else) when the README changes them.
SEED_STEPS = ("--steps 1000", "--steps 150")
BUDGET = ("model.learn(10_000", "model.learn(1_100")
PRESET = ('preset="tiny"', 'preset="debug"')


def fenced_blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README.read_text(), flags=re.DOTALL)


def shrink(text: str, *pairs: tuple[str, str]) -> str:
    for old, new in pairs:
        assert old in text, f"the README example no longer contains {old!r}; update tests/test_readme.py"
        text = text.replace(old, new)
    return text


def first_block_with(language: str, needle: str) -> str:
    blocks = [b for b in fenced_blocks(language) if needle in b]
    assert blocks, f"no ```{language} block with {needle!r} in the README"
    return blocks[0]


@pytest.mark.timeout(600)
def test_readme_example_records_seed_data_trains_saves_and_loads(tmp_path):
    env = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path / "datasets")}
    command = first_block_with("bash", "sb3_raif.experts collect")
    command = shrink(command.replace("\\\n", " "), SEED_STEPS)
    assert command.startswith("python -m sb3_raif.experts collect")
    args = shlex.split(command)
    subprocess.run([sys.executable, *args[1:]], check=True, env=env, cwd=tmp_path, timeout=300)

    code = shrink(first_block_with("python", "RAIF("), BUDGET, PRESET)
    script = tmp_path / "example.py"
    script.write_text(code + '\nprint("timesteps", model.num_timesteps, "updates", model._n_updates)\n')
    result = subprocess.run(
        [sys.executable, str(script)],
        check=True,
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=500,
    )
    assert (tmp_path / "raif_mc.zip").is_file()
    steps, updates = re.search(r"timesteps (\d+) updates (\d+)", result.stdout).groups()
    assert int(steps) == 1_100 and int(updates) > 0

    from sb3_raif import RAIF

    loaded = RAIF.load(tmp_path / "raif_mc.zip")
    assert loaded.num_timesteps == 1_100
