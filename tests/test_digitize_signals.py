"""The Qt-free Signal class."""

import gc

import pytest

from wingdigitizer.digitize.signals import Signal


def test_connect_emit_disconnect_order():
    s = Signal("x")
    seen = []
    a = s.connect(lambda *args: seen.append(("a", args)))
    s.connect(lambda *args: seen.append(("b", args)))
    s.emit(1, "two")
    assert seen == [("a", (1, "two")), ("b", (1, "two"))]
    s.disconnect(a)
    s.emit(3)
    assert seen[-1] == ("b", (3,))
    assert len(seen) == 3
    s.disconnect()
    s.emit(4)
    assert len(seen) == 3


def test_connect_twice_is_once_and_decorator_returns_slot():
    s = Signal()
    calls = []

    @s.connect
    def slot(x):
        calls.append(x)

    s.connect(slot)
    s.emit(5)
    assert calls == [5]
    assert slot(6) is None and calls == [5, 6]


def test_blocked_nests_and_drops():
    s = Signal()
    calls = []
    s.connect(calls.append)
    with s.blocked():
        with s.blocked():
            s.emit(1)
        s.emit(2)
        assert s.is_blocked
    s.emit(3)
    assert calls == [3]
    assert not s.is_blocked


def test_bound_methods_are_weak():
    s = Signal()

    class View:
        def __init__(self):
            self.n = 0

        def redraw(self, *args):
            self.n += 1

    v = View()
    s.connect(v.redraw)
    s.emit()
    assert v.n == 1
    assert s.n_slots == 1
    del v
    gc.collect()
    s.emit()  # no error; dead slot pruned
    assert s.n_slots == 0


def test_disconnect_bound_method():
    s = Signal()

    class V:
        n = 0

        def f(self):
            self.n += 1

    v = V()
    s.connect(v.f)
    s.disconnect(v.f)
    s.emit()
    assert v.n == 0


def test_failing_slot_does_not_stop_others():
    s = Signal()
    seen = []

    def bad(*_):
        raise RuntimeError("boom")

    s.connect(bad)
    s.connect(lambda *a: seen.append(a))
    with pytest.raises(RuntimeError, match="boom"):
        s.emit(1)
    assert seen == [(1,)]


def test_non_callable_rejected():
    with pytest.raises(TypeError):
        Signal().connect(42)
