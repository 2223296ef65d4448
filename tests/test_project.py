"""The HDF5 project file: round trip, relative sources, errors, atomic saves, autosave."""

import os
import shutil
import threading
import time

import h5py
import numpy as np
import pytest

from wingdigitizer.digitize import PointDef, Provenance, Review, Session
from wingdigitizer.errors import InputError
from wingdigitizer.io import project as project_io
from wingdigitizer.io.autosave import Autosaver
from wingdigitizer.io.project import (
    SCHEMA_VERSION,
    load_project,
    read_snapshot,
    save_project,
)
from wingdigitizer.synthetic import add_pixel_noise, locust_rig, random_points_in_volume, rig_volume


def make_session(tmp_path, *, calibrated=True, n_frames=15):
    rig = locust_rig()
    rng = np.random.default_rng(7)
    videos = tmp_path / "videos"
    videos.mkdir(exist_ok=True)
    sources = []
    for i in range(rig.n_cameras):
        p = videos / f"cam{i + 1}.cine"
        p.write_bytes(b"fake video")
        sources.append(p)
    s = Session(
        rig.n_cameras,
        n_frames,
        calibration=rig if calibrated else None,
        fps=974.0,
        sources=sources,
        frame_offsets=[0, 2, -1, 5],
        points=[
            PointDef("hw1", "hindwing"),
            PointDef("hw2", "hindwing"),
            PointDef("fw1", "forewing"),
            PointDef("head", "body"),
        ],
    )
    centre, radius = rig_volume("locust")
    X = random_points_in_volume(n_frames * 4, centre=centre, radius=radius / 2, rng=rng)
    uv = add_pixel_noise(rig.project(X.reshape(n_frames, 4, 3)), 0.3, rng)
    keep = rng.random(uv.shape[:3]) > 0.2
    c, f, p = np.nonzero(keep)
    prov = rng.choice([Provenance.MANUAL, Provenance.TRACKED, Provenance.EPIPOLAR], size=len(c))
    s.set_many(p, c, f, uv[c, f, p], provenance=prov)
    s.move(0, 1, 3, uv[1, 3, 0] + 25.0)
    s.accept(0, 1, 3)
    s.update_view_state(current_frame=3, zoom={"cam1": 2.0}, levels=[0, 255])
    s.rpe_threshold_px = 3.5
    if calibrated:
        s.reconstruct_all()
        s.move(2, 0, 9, uv[0, 9, 2] + 1.0)  # leave frame 9 stale on purpose
    return s


def assert_same_session(a: Session, b: Session):
    assert a.camera_names == b.camera_names
    assert a.n_frames == b.n_frames
    assert a.points == b.points
    np.testing.assert_array_equal(a.xy, b.xy)
    np.testing.assert_array_equal(a.provenance, b.provenance)
    np.testing.assert_array_equal(a.review, b.review)
    assert a.fps == b.fps
    np.testing.assert_array_equal(a.frame_offsets, b.frame_offsets)
    assert a.sources == b.sources
    assert a.view_state == b.view_state
    assert a.rpe_threshold_px == b.rpe_threshold_px
    assert a.sigma_px == b.sigma_px
    assert a.created == b.created
    ra, rb = a.results(), b.results()
    for name in ("X", "error_mm", "rpe", "n_views", "up_to_date"):
        np.testing.assert_array_equal(getattr(ra, name), getattr(rb, name), err_msg=name)
    if a.calibration is None:
        assert b.calibration is None
    else:
        for ca, cb in zip(a.calibration.cameras, b.calibration.cameras, strict=True):
            assert ca.name == cb.name and ca.image_size == cb.image_size
            np.testing.assert_allclose(ca.params, cb.params, rtol=0, atol=1e-12)


@pytest.mark.parametrize("ext", [".wdproj", ".h5"])
def test_round_trip_every_array_and_attribute(tmp_path, ext):
    s = make_session(tmp_path)
    path = tmp_path / f"trial{ext}"
    assert s.dirty
    out = save_project(s, path)
    assert out == path and not s.dirty and s.path == str(path)
    t = load_project(path)
    assert_same_session(s, t)
    assert not t.dirty and not t.can_undo and t.missing_sources == []
    assert t.path == str(path)
    assert list(t.stale_frames()) == [9]
    # cached results survive: the outlier queue needs no recomputation for fresh frames
    assert t.outliers(compute=False) == s.outliers(compute=False)
    assert t.outliers() == s.outliers()
    # the layout the docs promise
    with h5py.File(path, "r") as h:
        assert h["meta"].attrs["format"] == "wingdigitizer-project"
        assert h["meta"].attrs["schema_version"] == SCHEMA_VERSION
        assert h["meta"].attrs["fps"] == 974.0
        assert h["observations/xy"].dtype == np.float64
        assert h["observations/xy"].compression == "gzip"
        assert h["observations/provenance"].dtype == np.uint8
        paths = [p.decode() for p in h["sources/paths"][()]]
        assert paths == [f"videos/cam{i + 1}.cine" for i in range(4)]
        assert "json" in h["calibration"].attrs
        assert set(h["results"]) == {"X", "error_mm", "rpe", "n_views", "up_to_date"}


def test_round_trip_uncalibrated_and_empty(tmp_path):
    s = make_session(tmp_path, calibrated=False)
    save_project(s, tmp_path / "a.wdproj")
    assert_same_session(s, load_project(tmp_path / "a.wdproj"))
    e = Session(2, 1)  # no points at all
    e.sigma_px = 0.5
    save_project(e, tmp_path / "e.h5")
    t = load_project(tmp_path / "e.h5")
    assert_same_session(e, t)
    assert t.xy.shape == (2, 1, 0, 2)


def test_sources_are_relative_to_the_project(tmp_path):
    a = tmp_path / "a"
    a.mkdir()
    s = make_session(a)
    save_project(s, a / "p.wdproj")
    b = tmp_path / "moved"
    shutil.copytree(a, b)
    shutil.rmtree(a)
    t = load_project(b / "p.wdproj")
    assert t.missing_sources == []
    assert t.sources == tuple(str(b / "videos" / f"cam{i + 1}.cine") for i in range(4))


def test_missing_sources_load_anyway_and_can_be_relocated(tmp_path):
    s = make_session(tmp_path)
    save_project(s, tmp_path / "p.wdproj")
    os.remove(tmp_path / "videos" / "cam2.cine")
    os.remove(tmp_path / "videos" / "cam4.cine")
    t = load_project(tmp_path / "p.wdproj")
    assert [i for i, _ in t.missing_sources] == [1, 3]
    assert t.missing_sources[0][1] == str(tmp_path / "videos" / "cam2.cine")
    np.testing.assert_array_equal(t.xy, s.xy)  # the data are all there
    new = tmp_path / "elsewhere.cine"
    new.write_bytes(b"x")
    t.set_source(1, new)
    assert [i for i, _ in t.missing_sources] == [3] and t.sources[1] == str(new)


def _bytes(p):
    with open(p, "rb") as f:
        return f.read()


def test_a_results_file_given_as_a_project_says_what_it_is(tmp_path):
    results = tmp_path / "results.h5"  # `analyze -o results.h5` given where a project goes
    with h5py.File(results, "w") as h:
        h.attrs["format"] = "wingdigitizer-analysis"
    with pytest.raises(InputError, match="a results file written by `wingdigitizer analyze`"):
        load_project(results)


def test_not_a_project_is_a_clear_error_and_untouched(tmp_path):
    txt = tmp_path / "notes.wdproj"
    txt.write_text("hello", encoding="utf-8")
    with pytest.raises(InputError, match="not an HDF5 file") as ei:
        load_project(txt)
    assert str(txt) in str(ei.value)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as h:
        h["data"] = np.arange(3)
    before = _bytes(other)
    with pytest.raises(InputError, match="not a wingdigitizer project"):
        load_project(other)
    with pytest.raises(InputError, match="not found"):
        load_project(tmp_path / "nope.wdproj")
    # saving over them is refused too, and they stay as they were
    s = Session(1, 2, points=["a"])
    with pytest.raises(InputError, match="refusing to overwrite"):
        save_project(s, other)
    with pytest.raises(InputError, match="refusing to overwrite"):
        save_project(s, txt)
    assert _bytes(other) == before and txt.read_text(encoding="utf-8") == "hello"
    with pytest.raises(InputError, match="must end in"):
        save_project(s, tmp_path / "x.txt")
    assert sorted(os.listdir(tmp_path)) == ["notes.wdproj", "other.h5"]


def test_newer_schema_is_refused_both_ways(tmp_path):
    p = tmp_path / "new.wdproj"
    save_project(Session(1, 2, points=["a"]), p)
    with h5py.File(p, "r+") as h:
        h.attrs["schema_version"] = SCHEMA_VERSION + 1
        h["meta"].attrs["schema_version"] = SCHEMA_VERSION + 1
    before = _bytes(p)
    with pytest.raises(InputError, match="newer wingdigitizer") as ei:
        load_project(p)
    assert str(p) in str(ei.value) and "not changed" in str(ei.value)
    with pytest.raises(InputError, match="newer"):
        save_project(Session(1, 2), p)
    assert _bytes(p) == before


def test_damaged_project_is_a_clear_error(tmp_path):
    p = tmp_path / "d.wdproj"
    save_project(Session(2, 3, points=["a"]), p)
    with h5py.File(p, "r+") as h:
        del h["observations/review"]
    with pytest.raises(InputError, match="damaged.*review"):
        load_project(p)


def test_a_project_cut_short_says_how_much_is_there(tmp_path):
    """Tried as a new user would (issue 25): a project copied while it was cut short (an
    interrupted copy) said "Unable to synchronously open file (truncated file: eof = 200000,
    sblock->base_addr = 0, stored_eof = 1046121)"."""
    p = tmp_path / "whole.wdproj"
    save_project(Session(2, 30, points=["a", "b"]), p)
    data = _bytes(p)
    cut = tmp_path / "cut.wdproj"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as ei:
        load_project(cut)
    msg = str(ei.value)
    assert str(cut) in msg and "cut short" in msg, msg
    assert f"{len(data) // 2:,} of its {len(data):,} bytes" in msg, msg
    assert "sblock" not in msg and "synchronously" not in msg, msg


def test_failed_save_leaves_the_old_file_and_no_temp(tmp_path, monkeypatch):
    p = tmp_path / "keep.wdproj"
    s = Session(2, 4, points=["a"])
    s.place("a", 0, 1, (3.0, 4.0))
    save_project(s, p)
    good = _bytes(p)
    s.place("a", 1, 2, (5.0, 6.0))
    real_write = project_io._write

    def crash_half_way(h, snap, folder):
        real_write(h, snap, folder)
        del h["points"]
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(project_io, "_write", crash_half_way)
    with pytest.raises(OSError, match="No space"):
        save_project(s, p)
    assert s.dirty
    monkeypatch.setattr(project_io, "_write", real_write)

    def bad_replace(a, b):
        raise PermissionError(13, "locked by another program")

    monkeypatch.setattr(project_io.os, "replace", bad_replace)
    with pytest.raises(PermissionError):
        save_project(s, p)
    monkeypatch.undo()
    assert _bytes(p) == good
    # no temporary file; the lock file is the session's (one writer per project)
    assert sorted(os.listdir(tmp_path)) == ["keep.wdproj", "keep.wdproj.lock"]
    t = load_project(p)
    assert t.observation("a", 0, 1).xy == (3.0, 4.0) and t.observation("a", 1, 2).xy is None


def test_concurrent_saves_and_edits_always_leave_a_loadable_file(tmp_path):
    p = tmp_path / "busy.wdproj"
    s = Session(2, 200, points=["a", "b"])
    save_project(s, p)
    stop = threading.Event()
    errors = []

    def reader():
        while not stop.is_set():
            try:
                load_project(p)
            except Exception as exc:  # pragma: no cover - that is the failure
                errors.append(exc)
                return

    t = threading.Thread(target=reader)
    t.start()
    try:
        for k in range(30):
            s.place(k % 2, k % 2, k, (float(k), 1.0))
            save_project(s, p)
    finally:
        stop.set()
        t.join()
    assert errors == []
    assert load_project(p).n_observations() == 30


def test_autosaver_saves_in_the_background(tmp_path):
    p = tmp_path / "auto.wdproj"
    s = Session(2, 10, points=["a"])
    saved = []
    with Autosaver(s, p, interval_s=0.05) as auto:
        auto.saved.connect(lambda path, rev: saved.append((threading.current_thread().name, rev)))
        s.place("a", 0, 0, (1.0, 1.0))
        deadline = time.monotonic() + 5
        while s.dirty and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not s.dirty and p.exists()
        assert saved and saved[-1][0] == "wingdigitizer-autosave"
        assert load_project(p).observation("a", 0, 0).xy == (1.0, 1.0)
        s.place("a", 1, 1, (2.0, 2.0))
    # leaving the context stops the thread and flushes
    assert not auto.running and not s.dirty
    assert load_project(p).observation("a", 1, 1).xy == (2.0, 2.0)


def test_autosaver_respects_the_interval_and_flush(tmp_path):
    p = tmp_path / "slow.wdproj"
    s = Session(1, 100, points=["a"])
    auto = Autosaver(s, p, interval_s=60.0)
    try:
        s.place("a", 0, 0, (1.0, 1.0))
        deadline = time.monotonic() + 5
        while auto.n_saves == 0 and time.monotonic() < deadline:
            time.sleep(0.01)  # the first change is saved at once
        for k in range(1, 20):
            s.place("a", 0, k, (1.0, 1.0))
            time.sleep(0.005)
        assert auto.n_saves == 1 and s.dirty  # then not before 60 s
        assert auto.flush() is True and not s.dirty
        assert auto.flush() is False  # nothing new
        assert load_project(p).n_observations() == 20
    finally:
        auto.stop()


def test_autosaver_to_a_recovery_file_keeps_the_session_dirty(tmp_path):
    s = Session(1, 3, points=["a"])
    s.place("a", 0, 0, (1.0, 1.0))
    auto = Autosaver(s, tmp_path / "recovery.wdproj", interval_s=0.01, mark_saved=False)
    auto.stop()
    assert s.dirty and not auto.pending
    assert load_project(tmp_path / "recovery.wdproj").n_observations() == 1


def test_autosaver_reports_failures_and_retries(tmp_path):
    s = Session(1, 3, points=["a"])
    bad = tmp_path / "no such folder" / "p.wdproj"
    failures = []
    auto = Autosaver(s, bad, interval_s=0.02, start=False)
    auto.failed.connect(failures.append)
    auto.start()
    try:
        s.place("a", 0, 0, (1.0, 1.0))
        deadline = time.monotonic() + 5
        while len(failures) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert len(failures) >= 2 and isinstance(auto.last_error, InputError)
        assert s.dirty
    finally:
        auto.stop(flush=False)
    with pytest.raises(InputError, match="folder"):
        auto.flush()


def test_read_snapshot_does_not_build_a_session(tmp_path):
    s = make_session(tmp_path, calibrated=False)
    save_project(s, tmp_path / "x.wdproj")
    snap, missing = read_snapshot(tmp_path / "x.wdproj")
    assert missing == [] and snap.point_names == s.point_names
    assert snap.review.dtype == np.uint8 and (snap.review == Review.ACCEPTED).sum() == 1


def test_stale_temp_files_of_dead_processes_are_cleaned_up(tmp_path):
    import subprocess
    import sys

    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    pid = int(dead.stdout)
    p = tmp_path / "p.wdproj"
    stale = tmp_path / f".p.wdproj.{pid}.dead.tmp"
    fresh = tmp_path / f".p.wdproj.{pid}.fresh.tmp"
    mine = tmp_path / f".p.wdproj.{os.getpid()}.mine.tmp"
    other = tmp_path / ".other.wdproj.1.x.tmp"
    for f in (stale, fresh, mine, other):
        f.write_bytes(b"partial")
    old = time.time() - 3600
    for f in (stale, mine, other):
        os.utime(f, (old, old))
    save_project(Session(1, 2), p)
    left = sorted(f.name for f in tmp_path.iterdir())
    if os.name == "posix":
        assert stale.name not in left
    assert {fresh.name, mine.name, other.name, "p.wdproj"} <= set(left)
