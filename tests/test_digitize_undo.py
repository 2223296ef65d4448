"""Undo/redo: random edit sequences checked against a model of the history (hypothesis)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wingdigitizer.digitize import Session
from wingdigitizer.digitize.undo import Command, UndoStack
from wingdigitizer.errors import InputError

N_CAM, N_FRAMES = 2, 4


def state(s: Session):
    return (s.xy.copy(), s.provenance.copy(), s.review.copy(), s.point_names, s.point_groups)


def same(a, b) -> bool:
    return (
        a[0].shape == b[0].shape
        and np.array_equal(a[0], b[0], equal_nan=True)
        and np.array_equal(a[1], b[1])
        and np.array_equal(a[2], b[2])
        and a[3] == b[3]
        and a[4] == b[4]
    )


coord = st.floats(-50, 1500, allow_nan=False, width=32)
op = st.one_of(
    st.tuples(
        st.just("place"),
        st.integers(0, 9),
        st.integers(0, N_CAM - 1),
        st.integers(0, N_FRAMES - 1),
        coord,
        coord,
        st.sampled_from(["manual", "tracked", "epipolar"]),
    ),
    st.tuples(
        st.just("move"),
        st.integers(0, 9),
        st.integers(0, N_CAM - 1),
        st.integers(0, N_FRAMES - 1),
        coord,
        coord,
    ),
    st.tuples(st.just("end_drag")),
    st.tuples(
        st.just("delete"),
        st.integers(0, 9),
        st.integers(0, N_CAM - 1),
        st.integers(0, N_FRAMES - 1),
    ),
    st.tuples(
        st.just("accept"),
        st.integers(0, 9),
        st.integers(0, N_CAM - 1),
        st.integers(0, N_FRAMES - 1),
    ),
    st.tuples(
        st.just("set_many"),
        st.lists(
            st.tuples(
                st.integers(0, 9),
                st.integers(0, N_CAM - 1),
                st.integers(0, N_FRAMES - 1),
                st.one_of(coord, st.just(float("nan"))),
            ),
            min_size=1,
            max_size=6,
        ),
    ),
    st.tuples(st.just("add_point"), st.integers(0, 9)),
    st.tuples(st.just("delete_point"), st.integers(0, 9)),
    st.tuples(st.just("rename_point"), st.integers(0, 9), st.integers(0, 99)),
    st.tuples(st.just("move_point"), st.integers(0, 9), st.integers(0, 9)),
    st.tuples(st.just("group"), st.integers(0, 9), st.sampled_from(["", "hindwing", "body"])),
    st.tuples(st.just("batch"), st.integers(0, 9), st.integers(0, N_FRAMES - 1), coord),
    st.tuples(st.just("undo")),
    st.tuples(st.just("redo")),
)


def apply(s: Session, o, counter=[0]) -> None:  # noqa: B006 - a deliberate name counter
    kind = o[0]
    n = s.n_points
    try:
        if kind == "place" and n:
            s.place(o[1] % n, o[2], o[3], (o[4], o[5]), provenance=o[6])
        elif kind == "move" and n:
            if s.observation(o[1] % n, o[2], o[3]).xy is not None:
                s.move(o[1] % n, o[2], o[3], (o[4], o[5]))
        elif kind == "end_drag":
            s.end_drag()
        elif kind == "delete" and n:
            s.delete(o[1] % n, o[2], o[3])
        elif kind == "accept" and n:
            if s.observation(o[1] % n, o[2], o[3]).xy is not None:
                s.accept(o[1] % n, o[2], o[3])
        elif kind == "set_many" and n:
            pts, cams, frs, v = zip(*o[1], strict=True)
            s.set_many(
                [p % n for p in pts],
                list(cams),
                list(frs),
                np.stack([v, v], 1),
                provenance="tracked",
            )
        elif kind == "add_point":
            counter[0] += 1
            s.add_point(f"p{counter[0]}", index=o[1] % (n + 1))
        elif kind == "delete_point" and n:
            s.delete_point(o[1] % n)
        elif kind == "rename_point" and n:
            name = f"r{o[2]}"
            if name not in s.point_names:
                s.rename_point(o[1] % n, name)
        elif kind == "move_point" and n:
            s.move_point(o[1] % n, o[2] % n)
        elif kind == "group" and n:
            s.set_point_group(o[1] % n, o[2])
        elif kind == "batch" and n:
            with s.batch("two edits"):
                s.place(o[1] % n, 0, o[2], (o[3], 1.0))
                s.place(o[1] % n, 1, o[2], (1.0, o[3]))
    except InputError as exc:  # pragma: no cover - a bug in the test or the model
        raise AssertionError(f"unexpected InputError for {o}: {exc}") from exc


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(op, max_size=40))
def test_random_sequences_against_history_model(ops):
    s = Session(N_CAM, N_FRAMES, points=["a", "b"])
    history = [state(s)]
    idx = 0
    n_changes = []
    s.history_changed.connect(lambda: n_changes.append(1))
    for o in ops:
        if o[0] == "undo":
            could = s.can_undo
            s.undo()
            if could:
                idx -= 1
            assert same(state(s), history[idx]), f"after undo: {o}"
        elif o[0] == "redo":
            could = s.can_redo
            s.redo()
            if could:
                idx += 1
            assert same(state(s), history[idx]), f"after redo: {o}"
        else:
            apply(s, o)
            new = s._undo.index
            if new == idx + 1:
                history[new:] = [state(s)]
            else:
                assert new == idx, o  # a no-op or a merged drag
                history[idx] = state(s)
            idx = new
        assert s._undo.index == idx
    # all the way back, then all the way forward
    while s.can_undo:
        s.undo()
        idx -= 1
        assert same(state(s), history[idx])
    assert idx == 0 and same(state(s), history[0])
    while s.can_redo:
        s.redo()
        idx += 1
        assert same(state(s), history[idx])
    assert idx == len(history) - 1


def test_drag_merges_into_one_step_until_end_drag():
    s = Session(1, 2, points=["a"])
    s.place("a", 0, 0, (0.0, 0.0))
    for i in range(1, 30):
        s.move("a", 0, 0, (float(i), 0.0))
    assert s.undo_label == "Move point"
    s.end_drag()
    s.move("a", 0, 0, (100.0, 0.0))
    s.move("a", 0, 0, (101.0, 0.0))
    s.undo()
    assert s.observation("a", 0, 0).xy == (29.0, 0.0)
    s.undo()
    assert s.observation("a", 0, 0).xy == (0.0, 0.0)
    s.undo()
    assert s.observation("a", 0, 0).xy is None
    assert not s.can_undo
    s.redo()
    s.redo()
    assert s.observation("a", 0, 0).xy == (29.0, 0.0)


def test_moves_of_different_observations_do_not_merge():
    s = Session(2, 2, points=["a"])
    s.place("a", 0, 0, (0.0, 0.0))
    s.place("a", 1, 0, (0.0, 0.0))
    s.move("a", 0, 0, (1.0, 0.0))
    s.move("a", 1, 0, (2.0, 0.0))
    s.move("a", 1, 0, (3.0, 0.0))
    s.undo()
    assert s.observation("a", 1, 0).xy == (0.0, 0.0)
    assert s.observation("a", 0, 0).xy == (1.0, 0.0)


def test_failed_batch_rolls_back():
    s = Session(1, 3, points=["a"])
    s.place("a", 0, 0, (1.0, 1.0))
    with pytest.raises(RuntimeError):
        with s.batch("broken"):
            s.place("a", 0, 1, (2.0, 2.0))
            s.add_point("b")
            raise RuntimeError("tracker crashed")
    assert s.point_names == ("a",)
    assert s.observation("a", 0, 1).xy is None
    assert s.undo_label == "Place point"


def test_no_op_edits_make_no_undo_step():
    s = Session(1, 2, points=["a"])
    s.delete("a", 0, 0)
    assert not s.can_undo and not s.dirty
    s.place("a", 0, 0, (1.0, 2.0))
    s.place("a", 0, 0, (1.0, 2.0))
    assert s._undo.index == 1


def test_undo_stack_unlimited_and_generic():
    class Inc(Command):
        label = "inc"

        def redo(self, t):
            t.append(1)

        def undo(self, t):
            t.pop()

    target: list = []
    u = UndoStack(target)
    for _ in range(5000):
        u.push(Inc())
    assert len(target) == 5000 and u.can_undo and u.undo_label == "inc"
    while u.can_undo:
        u.undo()
    assert target == [] and u.redo_label == "inc"
    u.redo()
    u.push(Inc())
    assert not u.can_redo and len(u) == 2
