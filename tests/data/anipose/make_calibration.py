"""Write tests/data/anipose/calibration.toml with aniposelib itself (BSD-2-Clause).

    pip install aniposelib==0.8.0   # in a venv of its own: it pulls opencv-contrib-python
    python tests/data/anipose/make_calibration.py

Four cameras in a ring 0.7-0.8 m around a point they all look at, lengths in mm (aniposelib keeps the board's
unit; here a board measured in mm), one radial term each as anipose's default
``CameraGroup`` fits, written by ``CameraGroup.dump`` (the ``toml`` package's format with
its trailing commas). The numbers are fixed here, so the file is the same on every run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from aniposelib.cameras import Camera, CameraGroup

HERE = Path(__file__).parent


def look_at(centre: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's (rvec, tvec) of a camera at ``centre`` looking at ``target``, y down."""
    import cv2

    z = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: the camera's axes in the world
    return cv2.Rodrigues(R)[0].ravel(), -R @ centre


def cameras() -> list[Camera]:
    out = []
    target = np.array([0.0, 0.0, 100.0])
    specs = [  # name, f (px), k1, azimuth (deg), distance (mm), height (mm)
        ("A", 1150.0, 0.08, 0.0, 700.0, 350.0),
        ("B", 1130.0, 0.11, 80.0, 750.0, 250.0),
        ("C", 1160.0, 0.14, 170.0, 800.0, 450.0),
        ("D", 1140.0, 0.12, 265.0, 720.0, 300.0),
    ]
    for name, f, k1, az, dist, height in specs:
        a = np.radians(az)
        centre = np.array([dist * np.cos(a), dist * np.sin(a), height])
        rvec, tvec = look_at(centre, target)
        matrix = np.array([[f, 0.0, 959.5], [0.0, f, 539.5], [0.0, 0.0, 1.0]])
        out.append(
            Camera(
                name=name,
                size=(1920, 1080),
                matrix=matrix,
                dist=np.array([k1, 0.0, 0.0, 0.0, 0.0]),
                rvec=rvec,
                tvec=tvec,
            )
        )
    return out


if __name__ == "__main__":
    group = CameraGroup(cameras())
    group.metadata = {"adjusted": False, "error": 0.176}
    group.dump(str(HERE / "calibration.toml"))
    print(f"wrote {HERE / 'calibration.toml'}")
