"""The Analysis panel's "errors" tab: the seed's figure 8 and an RPE histogram per camera.

`ErrorPlots` draws an `wingdigitizer.analysis.error_report.ErrorReport`: mean 3D error
against mean RPE at each added noise level with the fitted line through the origin and the
line of the analytic slope beside it, the data's own RMS RPE marked on it, and the
reprojection errors of the project's reconstruction as one histogram per camera. The report
is computed by `project_error_report` in a `~wingdigitizer.gui.jobs.Job` (off the GUI
thread, with progress and cancel); this module only draws.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from wingdigitizer.analysis.error_report import ErrorReport, project_error_report, rpe_histogram
from wingdigitizer.errors import InputError
from wingdigitizer.gui import messages
from wingdigitizer.gui.jobs import Job
from wingdigitizer.gui.plot_legends import set_legend_title

__all__ = ["ErrorPlots"]

_CAMERA_COLORS = ("#e05252", "#52b352", "#5288e0", "#e0b040", "#c070e0", "#40c0c0")


REG_TITLE = "3D error against RPE (figure 8)"
HIST_TITLE = "reprojection error per camera"


class ErrorPlots(QtWidgets.QWidget):
    """Figure 8 and the per-camera RPE histograms (see the module docstring)."""

    reportChanged = QtCore.Signal()

    def __init__(self, window=None, parent=None) -> None:
        super().__init__(parent)
        self.window = window
        self.report: ErrorReport | None = None
        self.job: Job | None = None
        lay = QtWidgets.QVBoxLayout(self)
        row = QtWidgets.QHBoxLayout()
        self.compute_button = QtWidgets.QPushButton("Compute errors")
        self.compute_button.setToolTip(
            "Reproject the reconstructed points, add noise at several "
            "levels, re-triangulate (the seed's figure 8), in the "
            "background"
        )
        self.compute_button.clicked.connect(self.compute)
        self.label = QtWidgets.QLabel("No error analysis yet.")
        self.label.setWordWrap(True)
        row.addWidget(self.compute_button)
        row.addWidget(self.label, 1)
        lay.addLayout(row)
        self.plots = pg.GraphicsLayoutWidget()
        self.p_reg = self.plots.addPlot(row=0, col=0, title=REG_TITLE)
        self.p_reg.setLabel("bottom", "mean reprojection error (px)")
        self.p_reg.setLabel("left", "mean 3D error (mm)")
        self.p_hist = self.plots.addPlot(row=1, col=0, title=HIST_TITLE)
        self.p_hist.setLabel("bottom", "reprojection error (px)")
        self.p_hist.setLabel("left", "observations")
        for p in (self.p_reg, self.p_hist):
            p.getAxis("bottom").enableAutoSIPrefix(False)
            p.getAxis("left").enableAutoSIPrefix(False)
        lay.addWidget(self.plots, 1)

    def compute(self) -> Job | None:
        """Run `project_error_report` on the window's session in the background."""
        session = getattr(self.window, "session", None)
        if session is None:
            messages.error(self, "Errors", "Open a project first.")
            return None
        job = Job("Error analysis (figure 8)", project_error_report, session)
        # shown only while the window still shows the project it was computed for
        job.succeeded.connect(
            lambda report: (
                self.set_report(report)
                if getattr(self.window, "session", None) is session
                else None
            )
        )
        job.failed.connect(
            lambda exc, tb: messages.error(
                self, "Error analysis failed", str(exc), "" if isinstance(exc, InputError) else tb
            )
        )
        self.job = job
        if self.window is not None and hasattr(self.window, "run_job"):
            return self.window.run_job(job)
        return job.start()

    def session_changed(self) -> None:
        """Another project is shown (or none): the previous one's report goes."""
        if self.job is not None and not self.job.is_finished:
            self.job.cancel()
        self.job = None
        self.set_report(None)

    def set_report(self, report: ErrorReport | None) -> None:
        """Draw ``report`` (None clears)."""
        self.report = report
        for p in (self.p_reg, self.p_hist):
            p.clear()
            if p.legend is not None:
                p.legend.clear()
        # legends under the titles: in the dock's width a legend box covered the points
        set_legend_title(self.p_reg, REG_TITLE)
        set_legend_title(self.p_hist, HIST_TITLE)
        if report is None:
            self.label.setText("No error analysis yet.")
            self.reportChanged.emit()
            return
        g = report.regression
        x_hi = max(float(g.mean_rpe_px.max()), report.data_rms_rpe_px) * 1.1
        xs = np.array([0.0, x_hi])
        self.p_reg.plot(
            g.mean_rpe_px,
            g.mean_error_mm,
            pen=None,
            symbol="o",
            symbolSize=8,
            symbolBrush="#f0a030",
            name="Monte Carlo (one per noise level)",
        )
        self.p_reg.plot(
            xs,
            g.slope_mm_per_px * xs,
            pen=pg.mkPen("#f0a030", width=2),
            name=f"fit: {g.slope_mm_per_px:.4f} mm/px (R² {g.r2:.4f})",
        )
        self.p_reg.plot(
            xs,
            g.analytic_slope_mm_per_px * xs,
            pen=pg.mkPen("#cccccc", width=1, style=QtCore.Qt.PenStyle.DashLine),
            name=f"analytic covariance: {g.analytic_slope_mm_per_px:.4f} mm/px",
        )
        e = report.data_error_mm
        self.p_reg.plot(
            [report.data_rms_rpe_px],
            [e],
            pen=None,
            symbol="x",
            symbolSize=14,
            symbolBrush="#52b3ff",
            symbolPen="#52b3ff",
            name=f"this data: {report.data_rms_rpe_px:.2f} px -> {e:.3f} mm",
        )
        set_legend_title(
            self.p_reg,
            REG_TITLE,
            [
                ("#f0a030", "Monte Carlo (a dot per noise level)"),
                ("#f0a030", f"fit: {g.slope_mm_per_px:.4f} mm/px, R² {g.r2:.4f}"),
                ("#cccccc", f"analytic (dashed): {g.analytic_slope_mm_per_px:.4f} mm/px"),
                ("#52b3ff", f"this data (x): {report.data_rms_rpe_px:.2f} px, {e:.3f} mm"),
            ],
            1,
        )
        keys = []
        allr = np.concatenate([r for r in report.rpe if len(r)])
        top = max(0.1, float(np.percentile(allr, 99)))
        for k, (name, r) in enumerate(zip(report.camera_names, report.rpe, strict=True)):
            if not len(r):
                continue
            counts, edges = rpe_histogram(r, top=top)
            c = _CAMERA_COLORS[k % len(_CAMERA_COLORS)]
            self.p_hist.plot(
                edges,
                counts,
                stepMode="center",
                pen=pg.mkPen(c, width=2),
                name=f"{name}: RMS {np.sqrt(np.mean(r**2)):.2f} px (n={len(r)})",
            )
            keys.append((c, f"{name}: RMS {np.sqrt(np.mean(r**2)):.2f} px (n={len(r)})"))
        set_legend_title(self.p_hist, HIST_TITLE, keys, 1)
        diff = 100 * (g.slope_mm_per_px / g.analytic_slope_mm_per_px - 1)
        self.label.setText(
            f"{g.n_points} points, {g.n_observations} observations; slope "
            f"{g.slope_mm_per_px:.4f} mm/px, analytic {g.analytic_slope_mm_per_px:.4f}"
            f" ({diff:+.1f}%); data RMS RPE {report.data_rms_rpe_px:.2f} px -> mean "
            f"3D error {e:.3f} mm"
        )
        self.reportChanged.emit()
