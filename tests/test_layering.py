"""Imports flow one way: envs and common import nothing of the agent or the tooling; raif no
tooling, no diagnostics and none of the baselines built on it (daivpg, himst); diagnostics (the
pictures and probes of a trained agent) no tooling; experts nothing of the tooling that uses them
(rl-zoo3 runs, reports, benchmark, demo)."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sb3_raif"
TOOLING = ("sb3_raif.experts", "sb3_raif.report", "sb3_raif.zoo", "sb3_raif.benchmark", "sb3_raif.demo")
FORBIDDEN = {
    "envs": ("sb3_raif.raif", "sb3_raif.common", *TOOLING),
    "common": ("sb3_raif.raif", *TOOLING),
    "raif": (*TOOLING, "sb3_raif.diagnostics", "sb3_raif.daivpg", "sb3_raif.himst"),
    # pictures and probes read the agent; the agent never needs them to learn
    "diagnostics": (*TOOLING, "sb3_raif.daivpg", "sb3_raif.himst"),
    # the active-inference baselines build on raif/; raif/ never on them
    "daivpg": (*TOOLING, "sb3_raif.himst"),
    "himst": TOOLING,
    # experts make the seed data that rl-zoo3 runs, the benchmark and the demo use: never the reverse
    "experts": ("sb3_raif.zoo", "sb3_raif.report", "sb3_raif.benchmark", "sb3_raif.demo"),
}


def imported_modules(path: Path) -> set[str]:
    """Every module a file imports, at any depth (lazy imports inside functions included)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_imports_nothing_above_it(layer):
    offenders = []
    for path in sorted((PACKAGE / layer).rglob("*.py")):
        for module in imported_modules(path):
            if module.startswith(FORBIDDEN[layer]):
                offenders.append(f"{path.relative_to(PACKAGE)} imports {module}")
    assert not offenders, offenders


def test_the_rule_sees_lazy_imports(tmp_path):
    sample = tmp_path / "m.py"
    sample.write_text("def f():\n    from sb3_raif.experts.collect import collect_dataset\n")
    assert "sb3_raif.experts.collect" in imported_modules(sample)
