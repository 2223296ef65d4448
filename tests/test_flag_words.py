"""The review queue shows why an observation is flagged in a few words (issue 22, round 7):
every reason the outline matcher and the trackers write has a short form of its own, and the
queue's column shows it (the full reason in the tooltip and the detail line), also for
reasons saved with the project and read back."""

from __future__ import annotations

import ast
import inspect

import numpy as np
import pytest

from wingdigitizer.tracking import flag_words, outline, predictive, reference
from wingdigitizer.tracking.flag_words import SHORT_MAX, short_reason


def _known(text: str) -> bool:
    """`short_reason` has a form of its own for ``text`` (not its first-clause fallback)."""
    return any(pat.match(text) for pat, _ in flag_words._TABLE)


def _strings(node: ast.AST) -> list[str]:
    """Every (f-)string in an expression, its placeholders filled with "1.5" (a number, a
    camera name: the patterns take either), both branches of a conditional."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, ast.JoinedStr):
        return ["".join(v.value if isinstance(v, ast.Constant) else "1.5" for v in node.values)]
    if isinstance(node, ast.IfExp):
        return _strings(node.body) + _strings(node.orelse)
    if isinstance(node, ast.BoolOp):
        return [s for v in node.values for s in _strings(v)]
    return []


def _matcher_flags() -> list[str]:
    """The flags the outline matcher writes: each ``flag=...`` of `replace(...)` and
    `ViewMatch(...)`, each ``why = ...`` that becomes one, and `UNCHECKED_FLAG`; read from its
    source, so a new kind of flag without a short form fails here."""
    tree = ast.parse(inspect.getsource(outline))
    out = [outline.UNCHECKED_FLAG]
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "flag":
            out += _strings(node.value)
        elif isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id in ("why", "base") for t in node.targets
        ):
            out += _strings(node.value)
    # fragments appended to a base ("no edge in X agrees...: the nearest ...") are not flags
    return sorted({s for s in out if s and not s.startswith(":")})


def test_every_flag_the_outline_matcher_writes_has_a_short_form():
    flags = _matcher_flags()
    # the kinds `_finish` and its checks write (shallow, corner, step, vague, odd one out,
    # off the wing, edge-on click, lone camera, unchecked, no agreeing edge): all found
    assert len(flags) >= 11, flags
    for f in flags:
        short = short_reason(f)
        assert short and _known(f), f  # a form of its own, not the fallback
        assert len(short) <= SHORT_MAX, (f, short)
    # the measure is kept beside the kind
    assert short_reason("shallow crossing 9.8 deg (< 15); 3D from cam1+cam3") == ("shallow 9.8°")
    assert short_reason(
        "edge position uncertain (+-0.71 px > 0.5: a blurred or narrow margin); 3D from a+b"
    ) == ("edge ±0.71 px")
    assert short_reason(
        "its 3D point (from cam1+cam2 only) falls off the wing in cam4: another edge on the curve"
    ) == ("off wing in cam4")


def test_every_tracker_reason_has_a_short_form():
    texts = [
        getattr(reference, k).format(*([1.25] * getattr(reference, k).count("{")))
        for k in dir(reference)
        if k.startswith("REASON_")
    ]
    texts += [t.format(*([1.25] * t.count("{"))) for t in predictive._WHY_TEXT.values()]
    assert len(texts) >= 15
    for t in texts:
        short = short_reason(t)
        assert short and _known(t), t
        assert len(short) <= SHORT_MAX, (t, short)
    assert short_reason(reference.REASON_RPE.format(7.31)) == "RPE 7.3 px"
    assert short_reason(reference.REASON_FAR.format(12.0, 4.1)) == "12.0 px off prediction"


def test_an_unknown_reason_shows_its_first_clause():
    assert short_reason("") == ""
    assert short_reason("outline: a new kind of flag (7 px); 3D from a+b") == "a new kind of flag"
    long = "x" * 40
    assert short_reason(long) == "x" * (SHORT_MAX - 1) + "…"


@pytest.fixture
def panel(qapp):
    from wingdigitizer.gui.outliers_panel import OutliersPanel

    p = OutliersPanel()
    p.resize(420, 300)
    yield p
    p.deleteLater()


def test_the_queue_shows_saved_outline_and_tracker_reasons_in_the_column(panel, tmp_path):
    """Reasons as saved in a project (`test_flag_reasons_saved`): read back, each flagged
    row's column shows the short form, its tooltip and the detail line the full reason."""
    from wingdigitizer.digitize.observations import Review
    from wingdigitizer.digitize.session import Session
    from wingdigitizer.io.project import load_project, save_project
    from wingdigitizer.tracking.common import session_flag_reasons
    from wingdigitizer.tracking.outline_session import with_outline_reasons

    corner = (
        "edge direction ill-defined (coherence 0.61 < 0.8: a corner or a junction); 3D from c1+c3"
    )
    odd = (
        "disagrees with the other cameras: 3.4 px (2.6 sd) from where they place it; 3D from c1+c2"
    )
    s = Session(3, 2, points=["a", "o01"])
    s.set_many(
        1,
        [1, 2],
        0,
        np.array([[5.0, 6.0], [7.0, 8.0]]),
        provenance="epipolar",
        review=Review.FLAGGED,
    )
    s.note_flag_reasons("outline", [1, 2], 0, 1, [corner, odd])
    s.set_many(0, [0], 1, np.array([[1.0, 2.0]]), provenance="tracked", review=Review.FLAGGED)
    s.note_flag_reasons("tracker", [0], 1, 0, [reference.REASON_SCORE.format(0.41)])
    back = load_project(save_project(s, tmp_path / "f.wdproj"), read_only=True)
    queue = with_outline_reasons(back, back.outliers())
    assert len(queue) == 3, queue
    panel.set_queue(queue, back.point_names, back.camera_names, reasons=session_flag_reasons(back))
    cells = {
        (o.camera, o.frame, o.point): panel.table.item(r, 4) for r, o in enumerate(panel.queue)
    }  # the Flag column
    assert cells[(1, 0, 1)].text() == "corner, coh 0.61 · outline"
    assert cells[(1, 0, 1)].toolTip() == f"outline match flagged: {corner}"
    assert cells[(2, 0, 1)].text() == "disagrees 3.4 px · outline"
    assert cells[(2, 0, 1)].toolTip() == f"outline match flagged: {odd}"
    assert cells[(0, 1, 0)].text() == "poor match 0.41 · tracker"
    assert cells[(0, 1, 0)].toolTip() == "flagged by the tracker: poor match (score 0.41)"
    assert all(panel.table.item(r, 3).text() == "-" for r in range(3))  # RPE: unknown
    r = next(r for r, o in enumerate(panel.queue) if (o.camera, o.point) == (2, 1))
    panel.choose(r)
    assert panel.why.text().endswith(f"outline match flagged: {odd} (RPE unknown)")


def test_rpe_flags_say_which_residual(panel):
    from wingdigitizer.digitize.flags import Outlier

    queue = [Outlier(0, 0, 1, 7.25), Outlier(2, 0, 0, 5.5, others=True)]
    panel.set_queue(queue, ["a"], ["c1", "c2"])
    assert [panel.table.item(r, 3).text() for r in range(2)] == ["7.25", "5.50 vs others"]
    assert [panel.table.item(r, 4).text() for r in range(2)] == [
        "RPE > threshold",
        "off the other cameras",
    ]
    assert panel.table.item(1, 4).toolTip().startswith("px from this click to where the other")


def test_an_rpe_outlier_the_matcher_or_the_tracker_flagged_shows_their_reason(panel):
    """A shallow crossing's view lies off along the edge: its RPE is above the threshold
    too, and the queue ranks it by the residual; the Flag column still gives the matcher's
    reason (in the window, on the demo, a stroke along the leading edge gave two such rows
    that read only "off where the others put it"). Likewise a tracker's."""
    from wingdigitizer.digitize.flags import Outlier
    from wingdigitizer.digitize.observations import Review
    from wingdigitizer.digitize.session import Session
    from wingdigitizer.tracking.outline_session import with_outline_reasons

    shallow = "shallow crossing 3.8 deg (< 15); 3D from cam1+cam4"
    s = Session(3, 1, points=["o01"])
    s.set_many(0, [1], 0, np.array([[5.0, 6.0]]), provenance="epipolar", review=Review.FLAGGED)
    s.note_flag_reasons("outline", [1], 0, 0, [shallow])
    rpe_row = Outlier(0, 0, 1, 18.09, "rpe", True)  # as `Session.outliers` ranks it
    [o] = with_outline_reasons(s, [rpe_row])
    assert o.reason == f"outline: {shallow}" and o.rpe == 18.09 and o.others
    tracked = Outlier(0, 0, 2, 7.5, "rpe")
    panel.set_queue(
        [o, tracked], ["o01"], ["c1", "c2", "c3"], reasons={(2, 0, 0): "poor match (score 0.4)"}
    )
    assert panel.table.item(0, 3).text() == "18.09 vs others"
    assert panel.table.item(0, 4).text() == "shallow 3.8° · outline"
    assert panel.table.item(1, 4).text() == "poor match 0.4 · tracker"
    panel.choose(0)
    assert panel.why.text() == (
        f"Frame 1, o01, c2: outline match flagged: {shallow} "
        "(18.09 px from where the other cameras put it)"
    )
    panel.choose(1)
    assert panel.why.text() == (
        "Frame 1, o01, c3: flagged by the tracker: poor match (score 0.4) (RPE 7.50 px)"
    )
