"""Per-field events of the session's metadata (issue 20): `Session.meta_events.<field>`
fires for its field only, after ``meta_changed(key)``; every key is a `MetaKey`."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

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


# ------------------------------------------------- the points' and observations' events
def test_each_kind_of_point_change_has_its_own_event_after_points_changed():
    from wingdigitizer.digitize.events import PointChange

    s = Session(2, 5)
    order: list[tuple] = []
    s.points_changed.connect(lambda kind, idx: order.append(("all", kind, list(idx))))
    for k in PointChange:
        s.point_events[k].connect(lambda *a, k=k: order.append((str(k), *map(_plain, a))))
    s.add_point("a")
    s.add_point("b")
    s.rename_point("a", "a2")
    s.set_point_group("b", "forewing")
    s.move_point("b", 0)
    s.delete_point("a2")
    assert order == [
        ("all", "added", [0]),
        ("added", [0]),
        ("all", "added", [1]),
        ("added", [1]),
        ("all", "renamed", [0]),
        ("renamed", [0]),
        ("all", "regrouped", [1]),
        ("regrouped", [1]),
        ("all", "moved", [1, 0]),
        ("moved", 1, 0),  # (old, new) as ints
        ("all", "deleted", [1]),
        ("deleted", [1]),
    ]
    assert all(type(e[1]) is str for e in order if e[0] == "all")  # plain strings, as before


def _plain(a):
    return a.tolist() if hasattr(a, "tolist") else a


def test_each_kind_of_observation_edit_has_its_own_event_after_changed():
    from wingdigitizer.digitize.events import EditKind

    s = Session(2, 5)
    s.add_point("a")
    seen: list[tuple] = []
    s.changed.connect(lambda kind, c, f, p: seen.append(("all", kind)))
    for k in EditKind:
        s.observation_events[k].connect(
            lambda c, f, p, k=k: seen.append((str(k), c.tolist(), f.tolist(), p.tolist()))
        )
    s.place("a", 1, 3, (10.0, 20.0))
    s.accept("a", 1, 3)
    s.undo()
    assert seen == [
        ("all", "place"),
        ("place", [1], [3], [0]),
        ("all", "review"),
        ("review", [1], [3], [0]),
        ("all", "undo"),
        ("undo", [1], [3], [0]),
    ]


def test_an_event_group_names_its_events_and_refuses_bad_names():
    from wingdigitizer.digitize.events import EventGroup

    g = EventGroup("width", "height", owner="box")
    assert list(g) == ["width", "height"] and len(g) == 2 and "width" in g
    assert g["width"] is g.width and repr(g.width).startswith("Signal('box.width'")
    with pytest.raises(KeyError, match="no event 'depth'"):
        g["depth"]
    for bad in (("a", "a"), ("_x",), ("not a name",)):
        with pytest.raises(ValueError):
            EventGroup(*bad)


def test_the_gui_bridge_has_a_twin_of_every_per_field_event(qapp):
    """Each of the session's per-field events reaches its own Qt signal (and stops after
    `detach`)."""
    pytest.importorskip("PySide6")
    from wingdigitizer.digitize.events import PointChange
    from wingdigitizer.gui.bridge import ModelBridge

    s = Session.from_rig(locust_rig(), 4)
    bridge = ModelBridge()
    bridge.attach(s)
    got: list[str] = []
    for k in MetaKey:
        bridge.meta_field_signal(k).connect(lambda k=k: got.append(f"meta:{k}"))
    for k in PointChange:
        bridge.point_change_signal(k).connect(lambda *a, k=k: got.append(f"points:{k}"))
    s.fps = 250.0
    s.sigma_px = 0.5
    s.add_point("a")
    s.add_point("b")
    s.move_point("b", 0)
    assert got == ["meta:fps", "meta:sigma_px", "points:added", "points:added", "points:moved"]
    bridge.detach()
    s.fps = 300.0
    s.delete_point("a")
    assert len(got) == 5
