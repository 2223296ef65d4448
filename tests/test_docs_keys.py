"""The key tables of README.md and docs/gui.md are the action table's (`gui/actions.py`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from wingdigitizer.gui.actions import (
    KEYS_BEGIN,
    KEYS_END,
    ActionSpec,
    default_actions,
    key_table_markdown,
    replace_key_table,
)
from wingdigitizer.gui.feature_actions import all_actions

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("doc", ["README.md", "docs/gui.md"])
def test_the_docs_key_table_is_generated_from_the_action_table(doc):
    text = (ROOT / doc).read_text(encoding="utf-8")
    table = all_actions()  # the built-in actions and the feature modules' (Track, outline)
    assert replace_key_table(text, table) == text, (
        f"{doc}: the key table differs from the actions; run python -m wingdigitizer.gui.actions"
    )
    block = text[text.index(KEYS_BEGIN) + len(KEYS_BEGIN) : text.index(KEYS_END)]
    # every action with keys and a help text has its row, with all its keys
    for spec in table:
        if spec.help and spec.shortcuts:
            assert f"| {spec.help} |" in block


def test_a_changed_shortcut_makes_the_docs_stale():
    table = default_actions()
    text = f"x\n{KEYS_BEGIN}\n{key_table_markdown(table)}\n{KEYS_END}\ny"
    spec = table.specs["accept"]
    table.specs["accept"] = ActionSpec(**{**spec.__dict__, "shortcuts": ("Ctrl+K",)})
    assert replace_key_table(text, table) != text
    assert "| `Ctrl+K` | accept" in replace_key_table(text, table)
