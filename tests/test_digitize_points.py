"""Point definitions: parsing name files, add/rename/delete/reorder with undo."""

import numpy as np
import pytest

from wingdigitizer.digitize import PointDef, Provenance, Session, parse_point_names
from wingdigitizer.digitize.points import read_point_names
from wingdigitizer.errors import InputError


def test_parse_all_line_forms(tmp_path):
    text = """# wing landmarks
hindwing: hw tip
hindwing: hw base

forewing_tip, forewing
"quoted, name",body
plain
"""
    defs = parse_point_names(text)
    assert defs == [
        PointDef("hw tip", "hindwing"),
        PointDef("hw base", "hindwing"),
        PointDef("forewing_tip", "forewing"),
        PointDef("quoted, name", "body"),
        PointDef("plain", ""),
    ]
    p = tmp_path / "names.txt"
    p.write_text("name,group\na,g1\nb,g2\n", encoding="utf-8")
    assert read_point_names(p) == [PointDef("a", "g1"), PointDef("b", "g2")]


def test_parse_errors_name_line_and_file(tmp_path):
    p = tmp_path / "dup.txt"
    p.write_text("a\nb\na\n", encoding="utf-8")
    with pytest.raises(InputError, match=r"line 3.*'a'.*line 1") as ei:
        read_point_names(p)
    assert str(p) in str(ei.value)
    with pytest.raises(InputError, match="line 1"):
        parse_point_names("a,b,c\n")
    with pytest.raises(InputError, match="empty"):
        parse_point_names("hindwing:\n")
    with pytest.raises(InputError, match="not found"):
        read_point_names(tmp_path / "nope.txt")


def test_add_rename_group_delete_reorder_undo():
    s = Session(2, 5)
    events = []
    s.points_changed.connect(lambda kind, idx: events.append((kind, list(idx))))
    assert s.add_point("a", "hindwing") == 0
    assert s.add_point("b") == 1
    assert s.add_point("c", "body", index=0) == 0
    assert s.point_names == ("c", "a", "b")
    assert s.xy.shape == (2, 5, 3, 2)
    s.place("a", 1, 2, (10.0, 20.0))
    s.rename_point("a", "a2")
    s.set_point_group("b", "forewing")
    assert s.group_names() == ("body", "hindwing", "forewing")
    assert s.points_in_group("forewing") == (2,)
    s.move_point("a2", 2)
    assert s.point_names == ("c", "b", "a2")
    assert s.observation("a2", 1, 2).xy == (10.0, 20.0)
    s.delete_point("a2")
    assert s.point_names == ("c", "b") and s.xy.shape == (2, 5, 2, 2)
    # undo everything step by step
    assert s.undo() == "Delete point a2"
    assert s.observation("a2", 1, 2).xy == (10.0, 20.0)
    assert s.observation("a2", 1, 2).provenance == Provenance.MANUAL
    s.undo()  # reorder
    assert s.point_names == ("c", "a2", "b")
    s.undo()  # group
    assert s.points[2] == PointDef("b", "")
    s.undo()  # rename
    assert s.point_names == ("c", "a", "b")
    s.undo()  # place
    assert s.observation("a", 1, 2).xy is None
    for _ in range(3):
        s.undo()
    assert s.n_points == 0 and not s.can_undo
    while s.can_redo:
        s.redo()
    assert s.point_names == ("c", "b")
    kinds = [k for k, _ in events]
    assert {"added", "renamed", "regrouped", "moved", "deleted"} <= set(kinds)


def test_point_errors():
    s = Session(1, 3, points=["a"])
    with pytest.raises(InputError, match="already"):
        s.add_point("a")
    with pytest.raises(InputError, match="no point named"):
        s.rename_point("zz", "b")
    with pytest.raises(InputError, match="spaces"):
        s.add_point(" b")
    with pytest.raises(InputError, match="cannot move a point to position 3"):
        s.move_point("a", 3)
    s.add_point("b")
    with pytest.raises(InputError, match="already"):
        s.rename_point("b", "a")
    assert s.point_names == ("a", "b")


def test_import_point_names_one_undo_step(tmp_path):
    s = Session(2, 4, points=["tip"])
    p = tmp_path / "pts.txt"
    p.write_text("hindwing: tip\nhindwing: base\nbody: head\n", encoding="utf-8")
    added = s.import_point_names(p)
    assert added == [1, 2]
    assert s.points == (
        PointDef("tip", "hindwing"),
        PointDef("base", "hindwing"),
        PointDef("head", "body"),
    )
    assert s.undo() == "Import point names"
    assert s.points == (PointDef("tip", ""),)
    assert not s.can_undo


def test_initial_points_and_growth_keep_data():
    s = Session(3, 6, points=[PointDef("x", "g"), "y"])
    s.place("y", 2, 5, (1.5, 2.5))
    s.add_point("z", index=1)
    assert np.allclose(s.xy[2, 5, 2], (1.5, 2.5))
    assert np.isnan(s.xy[:, :, 1]).all()
