"""aniposelib's ``calibrate_rows`` on a wingdigitizer points table, as a whole process.

The peer of ``wingdigitizer calibrate --points`` in ``bench_calibration_targets.py --points``
(run as a fresh process there and timed start to exit, imports and reading included)::

    python tests/benchmarks/anipose_points_peer.py points.csv COLSxROWS PITCH WxH [WxH ...]

The table's columns are camera, instant, row, col, x, y (one row per detected dot); the
board is aniposelib's ``Checkerboard`` with the grid's corners as its points. Prints the
error ``calibrate_rows`` reports.
"""

from __future__ import annotations

import contextlib
import io
import sys

import numpy as np


def main(argv: list[str]) -> int:
    from aniposelib.boards import Checkerboard
    from aniposelib.cameras import CameraGroup

    path, shape, pitch, *sizes = argv
    cols, rows = (int(v) for v in shape.lower().split("x"))
    table = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")
    cams = list(dict.fromkeys(table["camera"].tolist()))
    board = Checkerboard(cols, rows, square_length=float(pitch))
    cgroup = CameraGroup.from_names(cams)
    for cam, size in zip(cgroup.cameras, sizes, strict=True):
        cam.set_size([int(v) for v in size.lower().split("x")])
    all_rows = []
    for name in cams:
        sel = table[table["camera"] == name]
        rows_k = []
        for i, inst in enumerate(dict.fromkeys(sel["instant"].tolist())):
            s = sel[sel["instant"] == inst]
            if len(s) < 8:
                continue
            ids = (s["row"] * cols + s["col"]).astype(int)
            corners = np.stack([s["x"], s["y"]], axis=1)[:, None].astype(np.float32)
            rows_k.append({"framenum": i, "corners": corners, "ids": ids[:, None]})
        all_rows.append(rows_k)
    np.random.seed(0)  # noqa: NPY002 (aniposelib resamples with the legacy global generator)
    with contextlib.redirect_stdout(io.StringIO()):  # calibrate_rows prints its cameras
        error = cgroup.calibrate_rows(all_rows, board, verbose=False)
    print(f"aniposelib calibrate_rows: error {error:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
