"""`open_project` returns the session and the file's state apart (`OpenedProject`);
`load_project` attaches that state to the session as before (issue 20)."""

from __future__ import annotations

import os

from wingdigitizer.digitize.session import Session
from wingdigitizer.io.lock import holder_of
from wingdigitizer.io.project import (
    OpenedProject,
    close_project,
    load_project,
    open_project,
    save_project,
)


def _project(tmp_path):
    path = tmp_path / "p.wdproj"
    s = Session(2, 5, points=["tip"], sources=[str(tmp_path / "gone0"), str(tmp_path / "gone1")])
    save_project(s, path)
    close_project(s)  # saving took the lock for this session
    return path


def test_open_project_keeps_the_file_state_off_the_session(tmp_path):
    path = _project(tmp_path)
    opened = open_project(path)
    assert isinstance(opened, OpenedProject)
    s = opened.session
    assert (s.path, s.read_only, s.project_lock, s.missing_sources) == (None, False, None, [])
    assert opened.path == os.path.abspath(path) and not opened.read_only
    assert [c for c, _ in opened.missing_sources] == [0, 1]  # both sources are gone
    assert opened.lock is not None and holder_of(path) is not None
    opened.close()
    assert holder_of(path) is None


def test_attach_gives_the_session_what_load_project_gives(tmp_path):
    path = _project(tmp_path)
    a = open_project(path, read_only=True).attach()
    b = load_project(path, read_only=True)
    for s in (a, b):
        assert s.path == os.path.abspath(path) and s.read_only and s.project_lock is None
        assert [c for c, _ in s.missing_sources] == [0, 1]
    opened = open_project(path)
    s = opened.attach()
    assert s.project_lock is opened.lock
    opened.close()
    assert s.project_lock is None and holder_of(path) is None


def test_a_snapshot_whose_cached_results_were_unreadable_saves_with_none_up_to_date(tmp_path):
    import h5py
    import numpy as np

    from wingdigitizer.io.project import read_snapshot

    path = _project(tmp_path)
    with h5py.File(path, "a") as h:
        del h["results/X"]  # the 3D cache damaged: it is recomputed, the rest is read
    snap, _ = read_snapshot(path)
    assert snap.results is None
    copy = save_project(snap, tmp_path / "copy.wdproj")
    with h5py.File(copy, "r") as h:
        assert h["results/X"].shape == (5, 1, 3)
        assert not np.asarray(h["results/up_to_date"][()]).any()
    s = load_project(copy, read_only=True)
    assert s.point_names == ("tip",)
