"""One atomic-write helper for every writer (issue 8, items 3, 5 and 7).

`wingdigitizer.io.atomic.replacing` follows symlinks (the target is replaced,
the link kept), keeps an existing file's permission bits, gives a new one the
umask's, and removes its temporary file on any failure. Every writer of the
package is checked through a symlink, so a writer that bypasses the helper
(replacing the link with a regular file) fails here.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from wingdigitizer.errors import InputError
from wingdigitizer.io.atomic import check_writable, replacing, write_text_atomic

posix_only = pytest.mark.skipif(os.name != "posix", reason="symlinks and modes are POSIX here")


def _mode(p: Path) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def _listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


# ------------------------------------------------------------------ the helper
@posix_only
def test_symlink_is_followed_and_kept(tmp_path):
    real = tmp_path / "data" / "real.txt"
    real.parent.mkdir()
    real.write_text("old")
    link = tmp_path / "link.txt"
    link.symlink_to(real)
    write_text_atomic(link, "new")
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert real.read_text() == "new"
    assert _listing(real.parent) == ["real.txt"] and _listing(tmp_path) == ["data", "link.txt"]


@posix_only
def test_permission_bits_kept_and_umask_for_new_files(tmp_path, umask_022):
    new = tmp_path / "new.txt"
    write_text_atomic(new, "x")
    assert _mode(new) == 0o644  # 0o666 & ~0o022, not mkstemp's 0o600
    old = tmp_path / "old.txt"
    old.write_text("x")
    os.chmod(old, 0o640)
    write_text_atomic(old, "y")
    assert _mode(old) == 0o640 and old.read_text() == "y"
    os.umask(0o077)
    write_text_atomic(old, "z")
    assert _mode(old) == 0o640  # an existing file keeps its bits whatever the umask


def test_failure_in_the_body_leaves_the_target_and_no_temp(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("keep")
    with pytest.raises(RuntimeError, match="boom"), replacing(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert p.read_text() == "keep" and _listing(tmp_path) == ["a.txt"]


def test_failed_rename_removes_the_temp(tmp_path, monkeypatch):
    p = tmp_path / "a.txt"
    p.write_text("keep")

    def refuse(a, b):
        raise PermissionError(13, "locked by another program")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(PermissionError):
        write_text_atomic(p, "new")
    monkeypatch.undo()
    assert p.read_text() == "keep" and _listing(tmp_path) == ["a.txt"]


def test_missing_folder_is_an_os_error_and_check_writable_says_so(tmp_path):
    with pytest.raises(FileNotFoundError):
        write_text_atomic(tmp_path / "nope" / "a.txt", "x")
    with pytest.raises(InputError, match="does not exist"):
        check_writable(tmp_path / "nope" / "a.txt")
    with pytest.raises(InputError, match="is a folder"):
        check_writable(tmp_path)
    check_writable(tmp_path / "fine.txt")
    assert _listing(tmp_path) == []  # the probe leaves nothing


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs a read-only /proc")
def test_check_writable_on_a_read_only_file_system():
    # /proc refuses new files even for root (chmod would not stop root).
    with pytest.raises(InputError, match="cannot write"):
        check_writable("/proc/wingdigitizer-test.json")


# ------------------------------------------------------------ every writer
def _rig():
    from wingdigitizer.synthetic import locust_rig

    return locust_rig()


def _session():
    from wingdigitizer.digitize.session import Session

    s = Session.from_rig(_rig(), 3, points=["a", "b"])
    s.place("a", 0, 0, (10.0, 20.0))
    s.place("a", 1, 0, (11.0, 21.0))
    return s


def _write_calibration(p):
    from wingdigitizer.io.calibration import save_calibration

    save_calibration(_rig(), p)


def _write_project(p):
    from wingdigitizer.io.project import close_project, save_project

    s = _session()
    save_project(s, p)
    close_project(s)


def _write_xypts(p):
    from wingdigitizer.io.dltdv import write_xypts

    write_xypts(p, np.zeros((2, 3, 1, 2)))


def _write_dlt(p):
    from wingdigitizer.io.dlt import save_dlt_coefficients

    save_dlt_coefficients(_rig(), p)


def _write_points_table(p):
    from wingdigitizer.calibration.points_table import write_points_table
    from wingdigitizer.synthetic.calibration_scenes import grid_observations, random_grid_poses

    rig = _rig()
    rng = np.random.default_rng(3)
    poses = random_grid_poses(rig, 3, 4, 2.0, 2, rng=rng)
    write_points_table(p, grid_observations(rig, 3, 4, 2.0, poses, sigma=0.1, rng=rng))


def _write_truth(p):
    from wingdigitizer.synthetic.demo import write_truth
    from wingdigitizer.synthetic.wing import WingScene

    write_truth(p, WingScene(n_frames=2), _rig())


def _write_frame_cache(p):
    import cv2

    from wingdigitizer.media.framecache_file import convert_to_frame_cache
    from wingdigitizer.media.images import ImageSequenceSource

    d = p.parent / "frames"
    d.mkdir(exist_ok=True)
    for i in range(3):
        cv2.imwrite(str(d / f"f{i:03d}.png"), np.full((4, 5), 10 * i, np.uint8))
    convert_to_frame_cache(ImageSequenceSource(d), p)


WRITERS = {
    "calibration.json": _write_calibration,
    "project.wdproj": _write_project,
    "t_xypts.csv": _write_xypts,
    "dlt.csv": _write_dlt,
    "points.csv": _write_points_table,
    "truth.npz": _write_truth,
    "cache.npy": _write_frame_cache,
}


@posix_only
@pytest.mark.parametrize("name", sorted(WRITERS))
def test_every_writer_goes_through_the_helper(tmp_path, name, umask_022):
    writer = WRITERS[name]
    real_dir = tmp_path / "real"
    real_dir.mkdir()
    real = real_dir / name
    writer(real)  # first write: a new file, the umask's bits
    assert _mode(real) == 0o644
    os.chmod(real, 0o640)
    link = tmp_path / name
    link.symlink_to(real)
    before = real.stat().st_mtime_ns
    os.utime(real, ns=(before - 10**9, before - 10**9))
    writer(link)
    assert link.is_symlink(), "the writer replaced the symlink by a regular file"
    assert real.stat().st_mtime_ns > before - 10**9, "the link's target was not rewritten"
    assert _mode(real) == 0o640, "the writer reset the existing file's permission bits"
    temps = [n for n in _listing(real_dir) + _listing(tmp_path) if ".tmp" in n]
    assert temps == []


def _write_dltdv_export(p):
    from wingdigitizer.io.dltdv import export_dltdv

    export_dltdv(_session(), str(p)[: -len("pointnames.csv")], reconstruct=False)


@pytest.mark.parametrize("name", sorted(WRITERS) + ["t_pointnames.csv"])
def test_every_writer_is_atomic(tmp_path, name, monkeypatch):
    """With the final rename refused, each writer fails and leaves the old file as it was:
    it wrote a temporary file and never the target itself."""
    writer = WRITERS.get(name, _write_dltdv_export)
    target = tmp_path / name
    writer(target)
    old = target.read_bytes()
    os.utime(target, ns=(0, 0))

    def refuse(a, b):
        raise PermissionError(13, "refused by the test")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(PermissionError, match="refused by the test"):
        writer(target)
    monkeypatch.undo()
    assert target.read_bytes() == old and target.stat().st_mtime_ns == 0
    assert [n for n in _listing(tmp_path) if ".tmp" in n] == []


@posix_only
def test_dltdv_pointnames_written_through_a_symlink(tmp_path):
    from wingdigitizer.io.dltdv import export_dltdv

    s = _session()
    real = tmp_path / "real"
    real.mkdir()
    (real / "t_pointnames.csv").write_text("old")
    (tmp_path / "t_pointnames.csv").symlink_to(real / "t_pointnames.csv")
    export_dltdv(s, str(tmp_path / "t_"))
    assert (tmp_path / "t_pointnames.csv").is_symlink()
    assert (real / "t_pointnames.csv").read_text().startswith("index,name,group")


# ------------------------------------------------------------- a full disk
FULL_DISK = textwrap.dedent(
    """
    import os, resource, signal, sys
    import numpy as np
    from wingdigitizer.digitize.session import Session
    from wingdigitizer.io.dltdv import export_dltdv
    from wingdigitizer.io.project import save_project

    os.chdir(sys.argv[1])
    s = Session(2, 2000, points=[f"p{i}" for i in range(20)])
    rng = np.random.default_rng(0)
    n = 20 * 2000
    s.set_many(np.repeat(np.arange(20), 2000), np.zeros(n, int), np.tile(np.arange(2000), 20),
               rng.random((n, 2)) * 100)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (50000, 50000))  # files stop growing at 50 kB
    for what, call in (("project", lambda: save_project(s, "x.wdproj")),
                       ("dltdv", lambda: export_dltdv(s, "t_"))):
        try:
            call()
            print(what, "written")
        except OSError as e:
            print(what, "OSError", e.errno)
    print(sorted(os.listdir(".")))
    """
)


@pytest.mark.skipif(not hasattr(__import__("signal"), "SIGXFSZ"), reason="needs RLIMIT_FSIZE")
def test_full_disk_leaves_no_temp_files_and_no_h5py_noise(tmp_path):
    r = subprocess.run(
        [sys.executable, "-c", FULL_DISK, str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).parents[1],
    )
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.splitlines()
    assert lines[0] == "project OSError 27" and lines[1] == "dltdv OSError 27", r.stdout
    # nothing at all: no *.tmp, no 0-byte csv, and the failed save let go of its lock
    assert lines[2] == "[]", r.stdout
    assert "Exception ignored" not in r.stderr and r.stderr.strip() == "", r.stderr[-2000:]
