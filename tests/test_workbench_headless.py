"""A whole digitizing session driven through the action table and the frame view model, no Qt.

The GUI's keys and menu entries call `ActionSpec` handlers with the `Workbench`; clicks and
drags call `Workbench.place` / `drag_to` / `finish_drag`. This test drives the same calls on a
synthetic locust rig with known 3D truth and checks what the camera views would draw
(`frame_view`): reprojection guides on the truth, epipolar curves through the truth, flags
on a wrong click, and the info panel's numbers. A subprocess proves the whole path imports
without PySide6.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from wingdigitizer.digitize import Review, Session
from wingdigitizer.digitize.frame_view import frame_view
from wingdigitizer.digitize.workbench import Workbench
from wingdigitizer.gui.actions import default_actions
from wingdigitizer.synthetic import locust_rig, random_points_in_volume

N_FRAMES = 12


def _distance_to_polyline(curve: np.ndarray, p: np.ndarray) -> float:
    a, b = curve[:-1], curve[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    return float(np.min(np.hypot(*(a + t[:, None] * ab - p).T)))


@pytest.fixture
def bench():
    rng = np.random.default_rng(9)
    rig = locust_rig()
    X = random_points_in_volume(3, radius=10.0, rng=rng)  # (3, 3) mm, the truth
    s = Session.from_rig(rig, N_FRAMES)
    for name in ("tip", "root", "mid"):
        s.add_point(name, "wing")
    s.clear_history()
    wb = Workbench(s)
    wb.nav.reset(s.n_frames, s.n_cameras, s.n_points)
    return wb, rig, X, rig.project(X)  # uv (n_cameras, 3, 2) exact projections


def test_a_session_through_the_action_handlers_and_the_frame_view(bench):
    wb, rig, X, uv = bench
    t = default_actions()
    s = wb.session
    # nothing to undo yet: the action is disabled and triggering it does nothing
    assert not t["undo"].enabled(wb) and t.trigger("undo", wb) is None

    # place "tip" in camera 0 (auto-advance to the next camera), then camera 1
    wb.auto_advance = "camera"
    revealed = []
    wb.reveal.connect(lambda c, x, y: revealed.append((c, x, y)))
    wb.place(0, *uv[0, 0])
    assert wb.nav.camera == 1 and revealed == []  # one view: nothing to predict yet
    v = wb.view()
    # the epipolar curve of the camera-0 click passes through the truth in every other view
    for c in (1, 2, 3):
        ((j, curve),) = v.overlays[c].curves
        assert j == 0
        assert _distance_to_polyline(curve, uv[c, 0]) < 1e-6  # px; exact click, measured 6e-13
    wb.place(1, *uv[1, 0])
    assert wb.nav.camera == 2
    # now two views: the camera it advanced to is revealed at the predicted position
    ((c, x, y),) = revealed
    assert (
        c == 2 and np.hypot(x - uv[2, 0, 0], y - uv[2, 0, 1]) < 1e-6
    )  # px; exact clicks, measured 5e-13
    v = wb.view()
    assert v.info.n_views == 2 and np.allclose(v.info.X, X[0], atol=1e-6)  # mm, measured 4e-14
    for c in range(4):
        assert np.hypot(*(v.overlays[c].guide - uv[c, 0])) < 1e-6
    assert np.allclose(s.predicted_xy(0, 3, 0), uv[3, 0], atol=1e-6)

    # a wrong click (15 px off) in camera 2: flagged there, the rule being RPE > 4 px
    wb.place(2, *(uv[2, 0] + (15.0, 0.0)))
    v = wb.view()
    assert v.overlays[2].selected_flagged and v.info.flagged[2]
    assert v.info.rpe[2] > 4.0
    # accept it with the key "A" (the active camera is where the click was: camera 2)
    wb.nav.set_camera(2)
    t.trigger("accept", wb)
    assert s.review[2, 0, 0] == Review.ACCEPTED
    assert not wb.view().overlays[2].selected_flagged
    # drag it onto the truth: the view model follows the drag, the session does not
    wb.drag_to(2, *uv[2, 0])
    v = wb.view()
    assert v.dragging and np.hypot(*(v.info.xy[2] - uv[2, 0])) < 1e-9
    assert np.hypot(*(np.array(s.observation(0, 2, 0).xy) - uv[2, 0])) > 14
    wb.finish_drag(2, *uv[2, 0])
    assert np.allclose(s.observation(0, 2, 0).xy, uv[2, 0]) and s.undo_label == "Move point"
    assert wb.view().info.rpe[2] < 1e-6  # px; exact again
    # delete it (the Delete key), undo twice (delete, move) with Ctrl+Z, redo once
    t.trigger("delete_obs", wb)
    assert s.observation(0, 2, 0).xy is None
    t.trigger("undo", wb)
    t.trigger("undo", wb)
    assert np.allclose(s.observation(0, 2, 0).xy, uv[2, 0] + (15.0, 0.0))
    assert t["redo"].text_when(wb) == "&Redo Move point"
    t.trigger("redo", wb)
    assert np.allclose(s.observation(0, 2, 0).xy, uv[2, 0])

    # next point (N), auto-advance to the next frame, step frames with the keys
    t.trigger("next_point", wb)
    assert s.point_names[wb.nav.point] == "root"
    wb.auto_advance = "frame"
    wb.place(0, *uv[0, 1])
    assert wb.nav.frame == 1
    t.trigger("next_big", wb)
    assert wb.nav.frame == 11  # 1 + 10, clamped to the last frame
    t.trigger("prev", wb)
    t.trigger("first", wb)
    assert wb.nav.frame == 0 and wb.play_direction == -1
    t.trigger("last", wb)
    assert wb.nav.frame == N_FRAMES - 1
    # the frame view of frame 0 shows what was placed there; of the last frame, nothing
    v0 = frame_view(s, 0, 0)
    assert np.isfinite(v0.overlays[0].xy[:2]).all(axis=1).tolist() == [True, True]
    assert not np.isfinite(wb.view().overlays[0].xy).any()
    # browsing did not change the document: the revision moved only with the edits
    rev = s.revision
    for _ in range(20):
        t.trigger("prev", wb)
    assert s.revision == rev


def test_each_model_action_calls_the_workbench_and_window_actions_need_the_window(bench):
    wb, *_ = bench
    t = default_actions()
    model = [a for a in t if a.target == "model"]
    assert {a.name for a in model} >= {"undo", "redo", "next", "prev", "accept", "delete_obs"}
    with pytest.raises(TypeError, match="needs the window"):
        t["save"].run(wb)
    with pytest.raises(ValueError, match="already registered"):
        t.register(t["save"])


def test_the_action_table_and_the_workbench_import_without_qt():
    code = textwrap.dedent("""
        import sys
        sys.modules["PySide6"] = None      # importing PySide6 now raises ImportError
        sys.modules["pyqtgraph"] = None
        from wingdigitizer.gui.actions import default_actions, key_table_markdown
        from wingdigitizer.digitize.workbench import Workbench
        from wingdigitizer.digitize.frame_view import frame_view
        t = default_actions()
        assert "| `F` or `→` | next frame |" in key_table_markdown(t)
        from wingdigitizer.gui.feature_actions import all_actions
        assert "| `Shift+O` |" in key_table_markdown(all_actions())
        try:
            import PySide6.QtCore
        except ImportError:
            print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
