"""docs/raif.md's map from the paper's equations to the code names what exists."""

import importlib
import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "raif.md"


def _resolve(dotted: str):
    parts = dotted.split(".")
    for split in range(len(parts), 0, -1):
        try:
            target = importlib.import_module(".".join(parts[:split]))
        except ImportError:
            continue
        for name in parts[split:]:
            target = getattr(target, name)
        return target
    raise ImportError(dotted)


def test_every_equation_row_names_an_existing_function():
    rows = re.findall(
        r"^\| (?:eq\. \d+|Alg\. \d) \| [^|]+ \| `(sb3_raif\.[\w.]+)` \|$", DOC.read_text(), re.M
    )
    assert len(rows) >= 13, "the table of equations is missing or was reformatted"
    for dotted in rows:
        assert callable(_resolve(dotted)), dotted
