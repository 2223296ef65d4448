"""Cost of the label declutter in one camera view (plain script, not collected by pytest).

Run from the repository root::

    QT_QPA_PLATFORM=offscreen python tests/benchmarks/bench_labels.py

Draws 34 labelled points (a DLTdv8 import of the issue's size) in a 400 x 400 view of a
1024 x 1024 camera, fitted (37 % zoom, where labels collide) and zoomed in (none collide),
and prints the time of one ``CameraView.set_points`` (markers, and the labels kept clear of
each other and of the selected point's ring and label), as every frame step calls it once
per view.
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))

import numpy as np  # noqa: E402
from PySide6 import QtWidgets  # noqa: E402


def main() -> None:
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    from wingdigitizer.gui.camera_view import CameraView

    v = CameraView(0, "cam1", 1024, 1024)
    v.resize(400, 400)
    v.show()
    app.processEvents()
    rng = np.random.default_rng(0)
    xy = rng.uniform(300, 700, (34, 2))
    names = [f"m{k:02d}" for k in range(34)]
    colors = ["#ffeb3b"] * 34
    v.set_selected(xy[5], "m05")
    for label, zoom in (("fitted", None), ("zoomed in", 60.0)):
        if zoom is not None:
            v.zoom_to(*xy[5], zoom)
            app.processEvents()
        n = 300
        t = time.perf_counter()
        for _ in range(n):
            v.set_points(xy, names, colors, hide=5)
        dt = (time.perf_counter() - t) / n
        print(
            f"{label:10s} zoom {v.zoom_percent():5.0f} %: set_points {dt * 1e3:.2f} ms, "
            f"{len(v.labels_item.texts)} of 33 labels drawn"
        )
    print("load:", os.getloadavg())
    v.close()


if __name__ == "__main__":
    main()
