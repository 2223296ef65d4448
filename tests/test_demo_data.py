"""The demo data set: what build_demo writes, that it is reused, rebuilt and cancelled right."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from wingdigitizer.errors import Cancelled
from wingdigitizer.io.calibration import load_calibration
from wingdigitizer.synthetic import locust_rig
from wingdigitizer.synthetic.demo import (
    DEMO_DIGITIZED_POINTS,
    DEMO_VERSION,
    build_demo,
    default_demo_dir,
    demo_scene,
    load_truth,
)
from wingdigitizer.synthetic.scene_render import SceneRenderer

N = 3  # frames in the small builds


def _mtimes(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("demo")
    calls = []
    paths = build_demo(root, n_frames=N, workers=1, progress=lambda f, m: calls.append((f, m)))
    return paths, calls


def test_build_writes_every_file(built):
    paths, calls = built
    assert paths.n_frames == N and paths.fps == 974.0
    assert paths.camera_names == ("cam1", "cam2", "cam3", "cam4")
    for d in paths.camera_dirs:
        files = sorted(p.name for p in d.iterdir())
        assert files == [f"frame_{i:06d}.png" for i in range(N)]
    manifest = json.loads(paths.manifest.read_text())
    assert manifest["version"] == DEMO_VERSION and manifest["complete"] is True
    assert manifest["n_frames"] == N and manifest["scene"]["fps"] == 974.0
    # progress: increasing, from 0 to 1
    fractions = [f for f, _ in calls]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0 and fractions == sorted(fractions)


def test_images_are_the_rendered_frames(built):
    from wingdigitizer.media import open_source

    paths, _ = built
    r = SceneRenderer(demo_scene(n_frames=N), locust_rig())
    for k, cam in enumerate(locust_rig().cameras):
        src = open_source(paths.camera_dirs[k])
        assert len(src) == N
        img = src.read(1)
        assert img.dtype == np.uint8 and img.shape == (cam.height, cam.width)
        np.testing.assert_array_equal(img, r.render(1, k))


def test_calibration_and_truth_files(built):
    paths, _ = built
    rig = load_calibration(paths.calibration)
    for a, b in zip(rig.cameras, locust_rig().cameras, strict=True):
        np.testing.assert_allclose(a.params, b.params, rtol=0, atol=1e-12)
    t = load_truth(paths.truth)
    assert t["markers"].shape == (N, 30, 3) and t["tip"].shape == (N, 3)
    assert t["markers_uv"].shape == (4, N, 30, 2) and t["markers_visible"].shape == (4, N, 30)
    assert t["outline"].shape[0] == N and t["outline_uv"].shape[:2] == (4, N)
    assert t["incidence"].shape == (N, 10) and t["twist"].shape == (N,)
    assert list(t["marker_names"]) == [f"m{i:02d}" for i in range(1, 31)]
    assert float(t["fps"]) == 974.0
    assert json.loads(str(t["scene_json"]))["start_phase"] == demo_scene().start_phase
    np.testing.assert_allclose(t["markers_uv"], rig.project(t["markers"]))
    # the truth is the demo scene's
    np.testing.assert_allclose(t["tip"], demo_scene(n_frames=N).tip(np.arange(N)))


def test_demo_project(built):
    pytest.importorskip("h5py")
    from wingdigitizer.io.project import load_project

    paths, _ = built
    assert paths.project is not None and paths.project.is_file()
    # read-only: no lock file appears beside the cached project (and vanishes again when the
    # session is collected, which made the reuse test below see a changed folder)
    s = load_project(paths.project, read_only=True)
    assert s.n_cameras == 4 and s.n_frames == N and s.fps == 974.0
    assert list(s.frame_offsets) == [0, 0, 0, 0] and not s.missing_sources
    assert [Path(p) for p in s.sources] == list(paths.camera_dirs)
    assert s.point_names == tuple(f"m{i:02d}" for i in range(1, 31)) + ("tip",)
    assert set(s.point_groups) == {"hindwing"}
    assert s.calibration is not None and s.calibration.names == paths.camera_names
    t = load_truth(paths.truth)
    xy = s.xy
    for name in DEMO_DIGITIZED_POINTS:
        j = s.point_index(name)
        if name == "tip":
            uv, vis = t["tip_uv"], t["tip_visible"]
        else:
            i = list(t["marker_names"]).index(name)
            uv, vis = t["markers_uv"][:, :, i], t["markers_visible"][:, :, i]
        got = xy[:, :, j]
        assert (np.isfinite(got).all(-1) == vis).all()
        err = np.abs(got[vis] - uv[vis])
        assert err.max() < 1.5 and 0.1 < np.sqrt(np.mean(err**2)) < 0.5  # 0.3 px clicks
    assert (s.provenance[np.isfinite(xy).all(-1)] == 1).all()  # manual
    assert s.n_observations() > 0.8 * len(DEMO_DIGITIZED_POINTS) * 4 * N


def test_second_call_reuses_the_data(built):
    paths, _ = built
    before = _mtimes(paths.root)
    msgs = []
    again = build_demo(paths.root, n_frames=N, workers=1, progress=lambda f, m: msgs.append(m))
    assert again == paths
    assert _mtimes(paths.root) == before  # nothing rewritten
    assert msgs == ["demo data found"]


def test_rebuilds_when_forced_incomplete_or_different(tmp_path):
    paths = build_demo(tmp_path, n_frames=4, workers=1, project=False)
    assert paths.project is None
    first = paths.frame_path(0, 0).stat().st_mtime_ns
    build_demo(tmp_path, n_frames=4, workers=1, project=False, force=True)
    assert paths.frame_path(0, 0).stat().st_mtime_ns != first
    # a missing frame makes the data incomplete
    paths.frame_path(2, 3).unlink()
    build_demo(tmp_path, n_frames=4, workers=1, project=False)
    assert paths.frame_path(2, 3).is_file()
    # fewer frames: stale frames are removed so the image sequences stay consistent
    small = build_demo(tmp_path, n_frames=2, workers=1, project=False)
    for d in small.camera_dirs:
        assert sorted(p.name for p in d.iterdir()) == ["frame_000000.png", "frame_000001.png"]
    assert load_truth(small.truth)["markers"].shape[0] == 2
    # an old version of the manifest is not trusted
    m = json.loads(small.manifest.read_text())
    m["version"] = DEMO_VERSION - 1
    small.manifest.write_text(json.dumps(m))
    t0 = small.frame_path(0, 0).stat().st_mtime_ns
    build_demo(tmp_path, n_frames=2, workers=1, project=False)
    assert small.frame_path(0, 0).stat().st_mtime_ns != t0


def test_cancel_leaves_no_manifest(tmp_path):
    with pytest.raises(Cancelled):
        build_demo(tmp_path, n_frames=3, workers=1, cancel=lambda: True)
    assert not (tmp_path / "manifest.json").exists()
    n = {"calls": 0}

    def later():
        n["calls"] += 1
        return n["calls"] > 2

    with pytest.raises(Cancelled):
        build_demo(tmp_path, n_frames=5, workers=1, cancel=later)
    assert not (tmp_path / "manifest.json").exists()
    paths = build_demo(tmp_path, n_frames=3, workers=1, project=False)  # and then it builds
    assert paths.manifest.is_file()


def test_process_pool_writes_the_same_images(tmp_path):
    """Two workers (the default on this machine) give byte-identical frames."""
    import cv2

    paths = build_demo(tmp_path, n_frames=8, workers=2, project=False)
    r = SceneRenderer(demo_scene(n_frames=8), locust_rig())
    for f in (0, 7):
        img = cv2.imread(str(paths.frame_path(3, f)), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(img, r.render(f, 3))


def test_default_demo_dir(monkeypatch, tmp_path):
    monkeypatch.setenv("WINGDIGITIZER_CACHE", str(tmp_path))
    assert default_demo_dir() == tmp_path / "demo"
    monkeypatch.delenv("WINGDIGITIZER_CACHE")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_demo_dir() == tmp_path / "home" / ".cache" / "wingdigitizer" / "demo"


def test_a_file_in_the_way_is_an_input_error(tmp_path):
    from wingdigitizer.errors import InputError

    f = tmp_path / "demo"
    f.write_text("not a folder")
    with pytest.raises(InputError, match="demo"):
        build_demo(f, n_frames=2, workers=1)
    assert os.path.isfile(f)


def test_a_second_builder_waits_for_the_first(tmp_path):
    """Two processes building one demo folder (a second `wingdigitizer demo`, the test
    processes of `pytest -n 2`): the second waits for the first's lock, then finds the data
    the first built and renders nothing; cancelled while waiting it writes nothing."""
    import shutil
    import threading
    import time

    from wingdigitizer.io.lock import try_exclusive_lock

    root = tmp_path / "demo"
    root.mkdir()
    # The "first builder": another open file description holding the OS lock.
    fd = os.open(root / ".build.lock", os.O_RDWR | os.O_CREAT)
    assert try_exclusive_lock(fd)
    stop = threading.Event()
    with pytest.raises(Cancelled):
        build_demo(
            root, n_frames=2, workers=1, cancel=stop.is_set, progress=lambda f, m: stop.set()
        )
    assert not (root / "manifest.json").exists() and not (root / "cam1").exists()

    msgs: list[str] = []
    done = threading.Event()
    t = threading.Thread(
        target=lambda: (
            build_demo(root, n_frames=2, workers=1, progress=lambda f, m: msgs.append(m)),
            done.set(),
        )
    )
    t.start()
    deadline = time.monotonic() + 60
    while "waiting for another process building the demo" not in msgs:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert not done.is_set()  # it waits while the lock is held
    # The first builder's data (built elsewhere and put there while the lock is held).
    shutil.copytree(
        build_demo(tmp_path / "other", n_frames=2, workers=1).root, root, dirs_exist_ok=True
    )
    before = _mtimes(root)
    os.close(fd)  # the first builder ends
    t.join(120)
    assert done.is_set() and (root / "manifest.json").is_file()
    assert msgs[-1] == "demo data found" and "building the demo data" not in msgs
    assert _mtimes(root) == before  # nothing rendered again
