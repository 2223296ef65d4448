"""Write corners.csv: the chessboard corners of CamOdoCal's fisheye images, by our detector.

Run from the repository's root with a checkout of github.com/hengli/camodocal beside it:

    PYTHONPATH=$PWD python tests/data/camodocal_fisheye/make_corners.py ../camodocal/data/images

`wingdigitizer.calibration.boards.detect_board_images` (cv2.findChessboardCornersSB, then
cv2.cornerSubPix with a window of a quarter of the corner spacing) finds the 9 x 6 inner
corners (camodocal's intrinsic_calib default board) in each ``img*.bmp``; the table has the
columns of ``calibrate --points`` (camera, instant, row, col, x, y), in pixels with (0, 0)
at the centre of the top-left pixel. Images where the whole board is not found are left out.
"""

from __future__ import annotations

import csv
import sys
import tempfile
from pathlib import Path

import numpy as np

from wingdigitizer.calibration.boards import Chessboard, detect_board_images

ROWS, COLS, SQUARE_MM = 6, 9, 120.0  # camodocal's default: 9 x 6 inner corners, 120 mm


def main(images: str) -> None:
    src = sorted(Path(images).glob("img*.bmp"), key=lambda p: int(p.stem[3:]))
    with tempfile.TemporaryDirectory() as tmp:
        cam = Path(tmp) / "fisheye"
        cam.mkdir()
        for f in src:
            (cam / f.name).symlink_to(f.resolve())
        obs, skipped = detect_board_images([cam], Chessboard(ROWS, COLS, SQUARE_MM))
    out = Path(__file__).with_name("corners.csv")
    with open(out, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["camera", "instant", "row", "col", "x", "y"])
        for i, name in enumerate(obs.instant_names):
            uv = obs.uv[0, i]
            if not np.isfinite(uv).all():
                continue
            for j, (x, y) in enumerate(uv):
                w.writerow(
                    ["fisheye", Path(name).stem, j // COLS, j % COLS, f"{x:.4f}", f"{y:.4f}"]
                )
    print(f"{out}: {len(obs.instant_names) - len(skipped)} of {len(src)} images; skipped:", skipped)


if __name__ == "__main__":
    main(sys.argv[1])
