"""Session: edits, events with indices, live 3D cache, RPE outlier queue, meta."""

import threading

import numpy as np
import pytest

from wingdigitizer.digitize import Outlier, Provenance, Review, Session
from wingdigitizer.errors import Cancelled, InputError
from wingdigitizer.synthetic import add_pixel_noise, locust_rig, random_points_in_volume, rig_volume


@pytest.fixture(scope="module")
def rig():
    return locust_rig()


def truth(rig, n_frames, n_points, seed=0):
    rng = np.random.default_rng(seed)
    centre, radius = rig_volume("locust")
    X = random_points_in_volume(n_frames * n_points, centre=centre, radius=radius * 0.5, rng=rng)
    X = X.reshape(n_frames, n_points, 3)
    return X, rig.project(X)  # (n_cam, n_frames, n_points, 2)


def filled(rig, n_frames=20, n_points=5, noise=0.1, seed=0):
    X, uv = truth(rig, n_frames, n_points, seed)
    uv = add_pixel_noise(uv, noise, np.random.default_rng(seed + 1))
    s = Session.from_rig(rig, n_frames, points=[f"p{i}" for i in range(n_points)])
    c, f, p = np.meshgrid(
        np.arange(rig.n_cameras), np.arange(n_frames), np.arange(n_points), indexing="ij"
    )
    s.set_many(
        p.ravel(), c.ravel(), f.ravel(), uv[c.ravel(), f.ravel(), p.ravel()], provenance="tracked"
    )
    return s, X, uv


# ------------------------------------------------------------------ events
def test_events_carry_the_touched_indices():
    s = Session(3, 10, points=["a", "b"])
    ev = []
    s.changed.connect(lambda kind, c, f, p: ev.append((kind, list(c), list(f), list(p))))
    hist = []
    s.history_changed.connect(lambda: hist.append(1))
    s.place("b", "cam3", 7, (1.0, 2.0))
    assert ev[-1] == ("place", [2], [7], [1])
    s.move("b", 2, 7, (3.0, 4.0))
    assert ev[-1] == ("move", [2], [7], [1])
    s.accept("b", 2, 7)
    assert ev[-1] == ("review", [2], [7], [1])
    s.delete("b", 2, 7)
    assert ev[-1] == ("delete", [2], [7], [1])
    s.undo()
    assert ev[-1] == ("undo", [2], [7], [1])
    n = s.set_many(["a", "a", "b"], [0, 0, 1], [1, 1, 2], [[1, 1], [5, 5], [2, 2]])
    assert n == 2  # duplicate (a, cam1, frame 1): last wins
    assert ev[-1][0] == "set"
    assert sorted(zip(ev[-1][1], ev[-1][2], ev[-1][3], strict=True)) == [(0, 1, 0), (1, 2, 1)]
    assert s.observation("a", 0, 1).xy == (5.0, 5.0)
    assert len(hist) == 6
    count = len(ev)
    with s.changed.blocked():
        s.place("a", 0, 0, (0.0, 0.0))
    assert len(ev) == count


def test_batch_holds_events_until_the_end():
    s = Session(1, 5, points=["a"])
    ev = []
    s.changed.connect(lambda *a: ev.append(a))
    with s.batch("several"):
        s.place("a", 0, 0, (1.0, 1.0))
        s.place("a", 0, 1, (1.0, 1.0))
        assert ev == []
    assert len(ev) == 2
    assert s.undo_label == "several"


def test_edit_validation():
    s = Session(2, 4, points=["a"])
    with pytest.raises(InputError, match="out of range"):
        s.place("a", 0, 4, (0, 0))
    with pytest.raises(InputError, match="no camera named"):
        s.place("a", "camX", 0, (0, 0))
    with pytest.raises(InputError, match="finite"):
        s.place("a", 0, 0, (np.nan, 0))
    with pytest.raises(InputError, match="no observation"):
        s.move("a", 0, 0, (1, 1))
    with pytest.raises(InputError, match="no observation"):
        s.accept("a", 0, 0)
    with pytest.raises(InputError, match="unknown provenance"):
        s.place("a", 0, 0, (0, 0), provenance="guessed")
    with pytest.raises(InputError, match="shape"):
        s.set_many([0, 0], [0, 1], [0, 0], np.zeros((3, 2)))
    assert not s.can_undo


def test_provenance_review_and_readonly_views():
    s = Session(2, 3, points=["a"])
    s.place("a", 1, 2, (5.0, 6.0), provenance="epipolar")
    o = s.observation("a", 1, 2)
    assert o.provenance == Provenance.EPIPOLAR and o.review == Review.UNREVIEWED
    s.accept("a", 1, 2)
    assert s.observation("a", 1, 2).review == Review.ACCEPTED
    s.move("a", 1, 2, (7.0, 6.0))  # a moved point needs a new review
    o = s.observation("a", 1, 2)
    assert o.review == Review.UNREVIEWED and o.provenance == Provenance.MANUAL
    with pytest.raises(ValueError):
        s.xy[0, 0, 0, 0] = 1.0
    assert s.n_observations() == 1
    assert s.accept_many([0, 0], [0, 1], [2, 2]) == 1  # the absent one is skipped


def test_meta_and_dirty():
    s = Session(2, 3)
    keys = []
    s.meta_changed.connect(keys.append)
    assert not s.dirty
    s.fps = 974
    s.set_frame_offset("cam2", -3)
    s.update_view_state(current_frame=2, zoom=1.5)
    s.rpe_threshold_px = 2.5
    assert keys == ["fps", "frame_offsets", "view_state", "rpe_threshold_px"]
    assert s.dirty
    assert s.video_frame(1, 2) == -1
    vs = s.view_state
    vs["zoom"] = 99  # a copy
    assert s.view_state["zoom"] == 1.5
    with pytest.raises(InputError, match="JSON"):
        s.view_state = {"x": object()}
    with pytest.raises(InputError):
        s.fps = -1
    with pytest.raises(InputError, match="whole"):
        s.frame_offsets = [0.5, 1]
    rev = s.revision
    s.mark_saved(rev)
    assert not s.dirty


# ----------------------------------------------------------------- live 3D
def test_reconstruct_frame_matches_rig(rig):
    s, X, uv = filled(rig, n_frames=6, n_points=4)
    r = s.reconstruct_frame(3)
    ref = rig.reconstruct(s.frame_xy(3))
    np.testing.assert_allclose(r.X, ref.X)
    np.testing.assert_allclose(r.rpe, ref.rpe)
    np.testing.assert_allclose(r.error_mm, ref.error_mm)
    assert np.all(r.n_views == rig.n_cameras)
    assert np.max(np.abs(r.X - X[3])) < 0.1  # mm, with 0.1 px noise
    assert r.X.shape == (4, 3) and r.rpe.shape == (rig.n_cameras, 4)


def test_cache_is_invalidated_per_frame(rig):
    s, X, uv = filled(rig, n_frames=12, n_points=3)
    got = []
    s.reconstructed.connect(lambda frames: got.append(list(frames)))
    full = s.reconstruct_all()
    assert full.up_to_date.all() and len(s.stale_frames()) == 0
    assert full.X.shape == (12, 3, 3) and full.rpe.shape == (rig.n_cameras, 12, 3)
    assert sorted(sum(got, [])) == list(range(12))
    s.move(1, 0, 5, uv[0, 5, 1] + 3.0)
    assert list(s.stale_frames()) == [5]
    partial = s.results()
    assert np.isnan(partial.X[5]).all()
    np.testing.assert_array_equal(partial.X[4], full.X[4])
    got.clear()
    again = s.reconstruct_all()
    assert got == [[5]]
    np.testing.assert_array_equal(again.X[4], full.X[4])
    assert not np.allclose(again.X[5, 1], full.X[5, 1])
    s.undo()
    np.testing.assert_allclose(s.reconstruct_frame(5).X, full.X[5])
    # single-view and unseen points give NaN, not errors
    s.delete(2, 0, 0)
    s.delete(2, 1, 0)
    s.delete(2, 2, 0)
    r = s.reconstruct_frame(0)
    assert np.isnan(r.X[2]).all() and r.n_views[2] == 1


def test_structural_changes_keep_cache_consistent(rig):
    s, X, uv = filled(rig, n_frames=5, n_points=3)
    full = s.reconstruct_all()
    s.add_point("new", index=1)
    r = s.results()
    assert r.X.shape == (5, 4, 3) and r.up_to_date.all()
    np.testing.assert_array_equal(r.X[:, 2], full.X[:, 1])
    s.move_point("new", 3)
    np.testing.assert_array_equal(s.results().X[:, 1], full.X[:, 1])
    s.delete_point("p0")
    assert s.results().X.shape == (5, 3, 3)
    assert len(s.stale_frames()) == 5  # p0 had observations in every frame
    s.undo()
    np.testing.assert_allclose(s.reconstruct_all().X[:, 0], full.X[:, 0])


def test_no_calibration_is_a_clear_error():
    s = Session(2, 3, points=["a"])
    with pytest.raises(InputError, match="no calibration"):
        s.reconstruct_frame(0)
    assert s.outliers() == []
    with pytest.raises(InputError, match="3 cameras"):
        s.calibration = locust_rig().subset([0, 1, 2])


def test_reconstruct_all_progress_and_cancel(rig, monkeypatch):
    s, X, uv = filled(rig, n_frames=40, n_points=2)
    monkeypatch.setattr("wingdigitizer.digitize.session._CHUNK_OBSERVATIONS", 10)  # 5 frames
    fractions = []
    calls = {"n": 0}

    def cancel():
        calls["n"] += 1
        return calls["n"] > 3

    with pytest.raises(Cancelled):
        s.reconstruct_all(progress=lambda f, m: fractions.append(f), cancel=cancel)
    assert len(s.stale_frames()) == 40 - 15  # three chunks of 5 frames were kept
    assert fractions == sorted(fractions) and 0 < fractions[-1] < 1
    fractions.clear()
    s.reconstruct_all(progress=lambda f, m: fractions.append(f))
    assert fractions[-1] == 1.0 and len(s.stale_frames()) == 0


def test_edits_during_a_background_reconstruction_stay_stale(rig):
    s, X, uv = filled(rig, n_frames=8, n_points=2)

    class EditingRig:
        """Wraps the rig; the first call edits frame 2 while 'computing' (another thread)."""

        def __init__(self, inner):
            self.inner, self.done = inner, False
            self.n_cameras, self.names, self.cameras = inner.n_cameras, inner.names, inner.cameras

        def reconstruct(self, uv, sigma=None):
            if not self.done:
                self.done = True
                t = threading.Thread(target=lambda: s.move(0, 1, 2, (500.0, 500.0)))
                t.start()
                t.join()
            return self.inner.reconstruct(uv, sigma=sigma)

    s.calibration = EditingRig(rig)
    s.reconstruct_all()
    assert list(s.stale_frames()) == [2]
    s.reconstruct_all()
    assert len(s.stale_frames()) == 0


# ---------------------------------------------------------------- outliers
def test_wrong_observation_tops_the_outlier_queue(rig):
    s, X, uv = filled(rig, n_frames=10, n_points=4, noise=0.2, seed=3)
    assert s.outliers() == []  # 0.2 px noise: nothing above 4 px
    bad = uv[2, 6, 1] + np.array([20.0, 0.0])
    s.move("p1", 2, 6, bad)
    queue = s.outliers()
    assert queue[0][:3] == (6, 1, 2)
    assert isinstance(queue[0], Outlier) and queue[0].rpe > 4.0
    assert [q.rpe for q in queue] == sorted((q.rpe for q in queue), reverse=True)
    assert all(q.frame == 6 and q.point == 1 for q in queue)
    # accepting removes exactly that entry
    s.accept("p1", 2, 6)
    after = s.outliers()
    assert (6, 1, 2) not in [q[:3] for q in after] and len(after) == len(queue) - 1
    # a stricter threshold flags more, a looser one fewer
    assert len(s.outliers(threshold=1000.0)) == 0
    # re-placing at the right spot recomputes: the queue empties
    s.place("p1", 2, 6, uv[2, 6, 1])
    assert s.outliers() == []
    # the threshold is adjustable on the session
    s.move("p1", 2, 6, uv[2, 6, 1] + np.array([3.0, 0.0]))
    assert s.outliers() == []
    s.rpe_threshold_px = 1.0
    assert s.outliers()[0][:3] == (6, 1, 2)


def test_outliers_without_compute_use_only_fresh_frames(rig):
    s, X, uv = filled(rig, n_frames=4, n_points=2, noise=0.0)
    s.reconstruct_all()
    s.move(0, 0, 1, uv[0, 1, 0] + 30.0)
    assert s.outliers(compute=False) == []
    assert s.outliers()[0][:3] == (1, 0, 0)


def test_events_are_emitted_on_the_thread_that_caused_them(rig):
    s, X, uv = filled(rig, n_frames=6, n_points=2)
    where = {}
    s.reconstructed.connect(
        lambda fr: where.setdefault("reconstructed", threading.current_thread().name)
    )
    s.changed.connect(lambda *a: where.setdefault("changed", threading.current_thread().name))
    with s.batch("held on the main thread"):
        t = threading.Thread(target=s.reconstruct_all, name="worker")
        t.start()
        t.join()
        assert where == {"reconstructed": "worker"}  # the main thread's batch does not hold it
        s.place(0, 0, 0, (1.0, 2.0))
        assert "changed" not in where
    assert where == {"reconstructed": "worker", "changed": "MainThread"}
