"""Helpers of the hostile-input suite (tests/test_hostile_*.py): a tiny project, one line."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from wingdigitizer.digitize.session import Session
from wingdigitizer.io.project import close_project, save_project


def one_error_line(capsys) -> str:
    """The one ``error:`` line a command printed on stderr (warnings aside), no traceback."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("warning")]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


def tiny_project(root: Path, name: str = "P.wdproj", n_frames: int = 4) -> Path:
    """Two cameras of 64x64 noise PNGs (shifted 1 px a frame), point ``a`` in frame 0."""
    rng = np.random.default_rng(0)
    cams = []
    for c in range(2):
        d = root / f"cam{c + 1}"
        if not d.exists():
            d.mkdir()
            base = (rng.random((64, 64)) * 255).astype(np.uint8)
            for f in range(n_frames):
                cv2.imwrite(str(d / f"frame_{f:06d}.png"), np.roll(base, f, axis=1))
        cams.append(str(d))
    s = Session(2, n_frames, camera_names=["c1", "c2"], sources=cams, points=["a"])
    s.place("a", 0, 0, (30.0, 30.0))
    s.place("a", 1, 0, (30.0, 30.0))
    p = root / name
    save_project(s, p)
    close_project(s)
    return p
