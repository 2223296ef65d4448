"""`wingdigitizer new-project`, `import-points`, `track`, `export-points` on PNG files."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from wingdigitizer.cli import main
from wingdigitizer.digitize.observations import Provenance
from wingdigitizer.digitize.session import Session
from wingdigitizer.io.calibration import save_calibration
from wingdigitizer.io.dltdv import export_dltdv
from wingdigitizer.io.project import load_project
from wingdigitizer.synthetic.sequences import cached_sequence, digitize_from_truth

MARKERS = [f"m{i + 1:02d}" for i in range(30)]
N_FRAMES = 42  # the first beat (reference) and 12 frames of the second


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    seq = cached_sequence(n_beats=3, wingbeat_frames=30, scale=0.75)
    root = tmp_path_factory.mktemp("trackcli")
    cams = []
    for c, frames in enumerate(seq.frames):
        d = root / f"cam{c + 1}"
        d.mkdir()
        for f in range(N_FRAMES):
            cv2.imwrite(str(d / f"frame_{f:06d}.png"), frames[f])
        cams.append(d)
    calib = save_calibration(seq.rig, root / "calib.json")
    # The clicks, as DLTdv8 files (the reference beat 0:30 and the tip everywhere).
    s = Session.from_rig(seq.rig, N_FRAMES, points=[*MARKERS, "tip"])
    digitize_from_truth(seq, s, range(30), tip_frames=range(N_FRAMES))
    export_dltdv(s, str(root / "clicks_"), reconstruct=False)
    return seq, root, cams, calib


def test_batch_workflow(files, capsys):
    seq, root, cams, calib = files
    proj = root / "trial.wdproj"
    args = ["new-project", "--calibration", str(calib), "-o", str(proj), "--fps", "974"]
    for c, d in enumerate(cams):
        args += ["--camera", f"{seq.rig.names[c]}={d}"]
    assert main(args) == 0
    assert "4 cameras, 42 frames, 974 fps, calibrated" in capsys.readouterr().out
    assert main(["import-points", str(proj), str(root / "clicks_xypts.csv")]) == 0
    assert "imported" in capsys.readouterr().out
    s = load_project(proj)
    assert s.point_names == (*MARKERS, "tip")
    n0 = s.n_observations()

    assert (
        main(
            ["track", str(proj), "--reference", "0:30", "--guide", "tip", "--frames", "30:42", "-q"]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "observations placed" in out and "review queue" in out
    s = load_project(proj)
    prov = np.asarray(s.provenance)
    tracked = prov == Provenance.TRACKED
    assert tracked[:, 30:42, :30].sum() > 200
    assert not tracked[:, :30].any() and not tracked[:, :, 30].any()  # clicks untouched
    xy = np.asarray(s.xy)[:, 30:42, :30]
    err = np.linalg.norm(xy - seq.truth["markers_uv"][:, 30:42], axis=-1)[tracked[:, 30:42, :30]]
    assert np.median(err) < 0.2  # measured 0.04 px
    assert s.n_observations() > n0

    assert main(["export-points", str(proj), "-o", str(root / "out_")]) == 0
    for kind in ("xypts", "xyzpts", "xyzres", "offsets", "pointnames"):
        assert (root / f"out_{kind}.csv").is_file()


def test_track_command_start_to_exit(files, tmp_path):
    """The real command in a fresh process: the predictive mode (without the fill back),
    saved to -o."""
    seq, root, cams, calib = files
    proj = tmp_path / "p.wdproj"
    args = ["new-project", "--calibration", str(calib), "-o", str(proj)]
    for c, d in enumerate(cams):
        args += ["--camera", f"{seq.rig.names[c]}={d}"]
    assert main(args) == 0
    assert main(["import-points", str(proj), str(root / "clicks_xypts.csv")]) == 0
    out = tmp_path / "tracked.wdproj"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "wingdigitizer",
            "track",
            str(proj),
            "--predictive",
            "--no-fill-back",
            "--frames",
            "28:36",
            "--points",
            "m01,m02,m03",
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "observations placed" in r.stdout
    s = load_project(out)
    assert (np.asarray(s.provenance)[:, 30:36, :3] == Provenance.TRACKED).sum() >= 3 * 2 * 6


def test_bad_input(files, tmp_path, capsys):
    seq, root, cams, calib = files
    proj = tmp_path / "p.wdproj"
    # camera names that are not the calibration's
    assert (
        main(
            [
                "new-project",
                "--calibration",
                str(calib),
                "--camera",
                f"x={cams[0]}",
                "-o",
                str(proj),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "cam1, cam2, cam3, cam4" in err
    assert main(["new-project", "--camera", "bad", "-o", str(proj)]) == 2
    args = ["new-project", "--calibration", str(calib), "-o", str(proj)]
    for c, d in enumerate(cams):
        args += ["--camera", f"{seq.rig.names[c]}={d}"]
    assert main(args) == 0
    assert main(["import-points", str(proj), str(root / "clicks_xypts.csv")]) == 0
    capsys.readouterr()
    before = load_project(proj).n_observations()
    assert main(["track", str(proj), "--reference", "0:30", "--guide", "nope"]) == 2
    assert "unknown guide point" in capsys.readouterr().err
    assert main(["track", str(proj), "--reference", "0:30"]) == 2  # no guide
    assert main(["track", str(proj), "--reference", "30:10", "--guide", "tip"]) == 2
    assert "--reference" in capsys.readouterr().err
    # a reference over every frame leaves nothing to track: said, not a silent zero
    assert main(["track", str(proj), "--reference", f"0:{N_FRAMES}", "--guide", "tip", "-q"]) == 0
    assert "warning: nothing to track: the reference 0:42 covers all 42" in capsys.readouterr().err
    # the videos are gone: a clear message, and nothing lost
    moved = cams[1].with_name("moved")
    cams[1].rename(moved)
    try:
        assert main(["track", str(proj), "--predictive"]) == 2
        err = capsys.readouterr().err
        assert "cannot track without the videos" in err and "cam2" in err
    finally:
        moved.rename(cams[1])
    assert load_project(proj).n_observations() == before


def test_read_ahead_keeps_decoding_ahead_of_the_tracker():
    """`ReadAhead` (the command's frame provider) returns the frames it wraps and queues the
    next ``count`` frames every ``count // 2`` frames in its direction, and again on a jump."""
    from wingdigitizer.tracking import ReadAhead

    class Frames:
        def __init__(self):
            self.calls = []

        def get_camera(self, camera, frame):
            return np.full((2, 2), 10 * frame + camera)

        def read_ahead(self, frame, direction=1, *, count=None):
            self.calls.append((frame, direction, count))
            return count

    inner = Frames()
    ra = ReadAhead(inner, direction=1, count=8)
    for f in range(20):
        for c in range(4):
            assert ra.get_camera(c, f)[0, 0] == 10 * f + c
    assert inner.calls == [(0, 1, 8), (4, 1, 8), (8, 1, 8), (12, 1, 8), (16, 1, 8)]
    ra.get_camera(0, 100)  # a jump (another range of frames)
    assert inner.calls[-1] == (100, 1, 8)
    back = Frames()
    ra = ReadAhead(back, direction=-1, count=8)
    for f in range(30, 20, -1):
        ra.get_camera(0, f)
    assert back.calls == [(30, -1, 8), (26, -1, 8), (22, -1, 8)]
