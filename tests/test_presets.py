"""The preset's fields in named groups, read and overridden by field name."""

from dataclasses import fields

import pytest

from sb3_raif.common.presets import PRESET_GROUPS, Preset, get_preset


def test_every_preset_field_is_in_exactly_one_group():
    grouped = [name for names in PRESET_GROUPS.values() for name in names]
    assert len(grouped) == len(set(grouped)), "a field in two groups"
    assert set(grouped) == {f.name for f in fields(Preset)} - {"name"}


def test_a_group_reads_its_values_and_overrides_keep_the_others():
    tiny = get_preset("tiny")
    changed = get_preset("tiny", kl_dyn=0.4)
    assert changed.group("world_model") == {**tiny.group("world_model"), "kl_dyn": 0.4}
    assert changed.group("sizes") == tiny.group("sizes") and tiny.group("batch") == {
        "batch_size": 16, "sequence_length": 64, "imagination_horizon": 8,
    }  # fmt: skip
    with pytest.raises(ValueError, match=r"Unknown preset group 'world'; groups: sizes, batch, world_model"):
        tiny.group("world")


def test_an_unknown_field_lists_the_fields_by_group():
    with pytest.raises(
        ValueError, match=r"Unknown preset field\(s\) \['kl_dynn'\].*world_model: unimix, free_bits"
    ):
        get_preset("tiny", kl_dynn=0.4)


def test_the_docs_table_lists_the_groups_as_the_code_has_them():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "raif.md").read_text()
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 2 and cells[0].split(" ")[0] in PRESET_GROUPS:
            rows[cells[0].split(" ")[0]] = tuple(name.strip("` ") for name in cells[1].split(","))
    assert rows == PRESET_GROUPS
