"""Make docs/images/incidence-definitions.png: the demo's frame 44 under each incidence
definition (docs/analysis.md). Run from the worktree root with QT_QPA_PLATFORM=offscreen:
    python docs/images/make_incidence_figure.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import pyqtgraph as pg  # noqa: E402
import pyqtgraph.exporters  # noqa: E402,F401
from PySide6 import QtWidgets  # noqa: E402

from wingdigitizer.analysis.pipeline import analyze_points  # noqa: E402
from wingdigitizer.analysis.wingdef import load_wing_definition, wing_definition_from_dict  # noqa: E402
from wingdigitizer.synthetic.demo import demo_scene  # noqa: E402
from wingdigitizer.synthetic.wing_points import digitized_positions  # noqa: E402

FRAME = 44


def main() -> None:
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    pg.setConfigOptions(background="w", foreground="k", antialias=True)
    scene = demo_scene()
    names, X = digitized_positions(scene)
    base = load_wing_definition("locust_hindwing").to_dict()
    base["stations"] = list(np.round(np.linspace(0.05, 0.95, 19), 3))
    win = pg.GraphicsLayoutWidget()
    win.resize(1000, 450)
    p1 = win.addPlot(row=0, col=0, title=f"demo frame {FRAME}: incidence along the wing")
    p1.setLabel("bottom", "station (fraction of root-to-tip length)")
    p1.setLabel("left", "incidence (deg)")
    p1.addLegend(offset=(10, -10))
    p1.setYRange(-42, 22)
    styles = {("parallel-to-sagittal-plane", "paper"): ("#c03030", pg.QtCore.Qt.PenStyle.SolidLine),
              ("parallel-to-sagittal-plane", "long-axis-rotation"): ("#c03030", pg.QtCore.Qt.PenStyle.DashLine),
              ("perpendicular-to-long-axis", "paper"): ("#3050c0", pg.QtCore.Qt.PenStyle.SolidLine),
              ("perpendicular-to-long-axis", "long-axis-rotation"): ("#3050c0", pg.QtCore.Qt.PenStyle.DashLine)}
    sag = None
    for (ch, dfn), (col, style) in styles.items():
        w = wing_definition_from_dict({**base, "chordlines": ch, "incidence": dfn})
        r = analyze_points(names, X[FRAME - 5: FRAME + 25], w, fps=scene.fps, cutoff=400.0)
        i = 5
        short = "sagittal" if ch.startswith("parallel") else "perpendicular"
        p1.plot(r.stations, r.incidence[i], pen=pg.mkPen(col, width=2, style=style),
                symbol="o", symbolSize=4, symbolBrush=col, name=f"{short} chords, {dfn}")
        if ch.startswith("parallel") and dfn == "paper":
            sag = r
    p2 = win.addPlot(row=0, col=1, title="sagittal sections (x forward, z up), mm")
    p2.setLabel("bottom", "x (mm)")
    p2.setLabel("left", "z (mm)")
    surf = sag.surfaces[5]
    for s in (0.2, 0.4, 0.6, 0.8):
        sec = surf.sections([s])
        le, te = sec["le"][0], sec["te"][0]
        m = surf.mesh(100, 50)
        row = int(round((s - surf.span_range[0]) / (surf.span_range[1] - surf.span_range[0]) * 99))
        p2.plot(m[row, :, 0], m[row, :, 2], pen=pg.mkPen("#888", width=1))
        p2.plot([te[0], le[0]], [te[2], le[2]], pen=pg.mkPen("#c03030", width=2),
                symbol="o", symbolSize=5, symbolBrush="#c03030")
        k = int(np.argmin(np.abs(sag.stations - s)))
        t = pg.TextItem(f"s={s:g}: {sag.incidence[5, k]:+.1f} deg", color="#c03030",
                        anchor=(1.05, 0.5))
        t.setPos(te[0], te[2])
        p2.addItem(t)
    p2.setXRange(-48, 3)
    app.processEvents()
    out = Path(__file__).with_name("incidence-definitions.png")
    pg.exporters.ImageExporter(win.scene()).export(str(out))
    print(out)


if __name__ == "__main__":
    main()
