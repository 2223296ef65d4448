"""Per-field events of the session's metadata (issue 20): `Session.meta_events.<field>`
fires for its field only, after ``meta_changed(key)``; every key is a `MetaKey`."""

from __future__ import annotations

import ast
from pathlib import Path

from wingdigitizer.digitize.meta import MetaKey
from wingdigitizer.digitize.session import Session
from wingdigitizer.synthetic import locust_rig


def test_each_field_has_its_own_event_after_meta_changed():
    s = Session.from_rig(locust_rig(), 4)
    order: list[str] = []
    s.meta_changed.connect(lambda key: order.append(f"meta:{key}"))
    for k in MetaKey:
        s.meta_events[k].connect(lambda k=k: order.append(f"field:{k}"))
    s.fps = 500.0
    s.rpe_threshold_px = 2.5
    s.frame_offsets = [0, 1, 0, 0]
    assert order == [
        "meta:fps",
        "field:fps",
        "meta:rpe_threshold_px",
        "field:rpe_threshold_px",
        "meta:frame_offsets",
        "field:frame_offsets",
    ]
    assert s.meta_events.fps is s.meta_events["fps"] is s.meta_events[MetaKey.FPS]


def test_every_metadata_key_the_session_emits_is_a_meta_key():
    src = Path(__file__).parents[1] / "wingdigitizer" / "digitize" / "meta.py"
    keys = {
        n.args[0].value
        for n in ast.walk(ast.parse(src.read_text(encoding="utf-8")))
        if isinstance(n, ast.Call)
        and getattr(n.func, "attr", "") == "_set_meta"
        and n.args
        and isinstance(n.args[0], ast.Constant)
    }
    assert keys and keys == {k.value for k in MetaKey}
