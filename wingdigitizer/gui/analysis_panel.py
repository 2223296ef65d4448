"""The analysis panel: run the wing analysis in the background, plot and export its results.

`install_analysis(window)` adds an "Analysis" menu and a dock to the main window. The
panel runs `wingdigitizer.analysis.pipeline.analyze_project` on the window's session
as a `~wingdigitizer.gui.jobs.Job` (progress, cancel; the session is not changed) and
shows, with pyqtgraph:

* incidence against spanwise station at chosen t-hat (the paper's figure 10);
* incidence, twist and camber against time for chosen stations;
* the chosen filter cut-offs per point and the residual autocorrelation of one of them,
  beside what white noise would leave and its 95 % band;
* the current frame's mesh coloured by local incidence (figure 4; `~wingdigitizer.gui.mesh_view`).

Every plot can be saved as PNG or SVG; the export buttons write results.h5, the CSV and
the meshes with the same functions as the command line. The numbers all come from the
`AnalysisResult`; this module only draws them.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from wingdigitizer.analysis.pipeline import AnalysisResult, analyze_project
from wingdigitizer.analysis.wingdef import load_wing_definition
from wingdigitizer.errors import InputError
from wingdigitizer.gui import messages
from wingdigitizer.gui.frame_numbers import shown
from wingdigitizer.gui.jobs import Job
from wingdigitizer.gui.mesh_view import _MeshView, frame_at_t_hat, incidence_colors
from wingdigitizer.gui.plot_legends import set_legend_title
from wingdigitizer.gui.style import scrolling

__all__ = ["AnalysisPanel", "frame_at_t_hat", "incidence_colors", "install_analysis"]

_T_HAT_COLORS = ("#e05252", "#52b352", "#5288e0", "#dddddd")  # the paper's red/green/blue/black
_STATION_COLORS = ("#f0a030", "#40c0c0", "#c070e0", "#a0d040", "#e06090")
#: Least height of each plot, px: a short dock scrolls its tab instead of squeezing the plots
#: (at 1920x1080 they were 40-80 px tall beside the other docks).
MIN_PLOT_HEIGHT = 150


class AnalysisPanel(QtWidgets.QWidget):
    """Controls, plots and exports of one wing analysis (see the module docstring)."""

    resultChanged = QtCore.Signal()

    def __init__(self, window=None, parent=None) -> None:
        super().__init__(parent)
        self.window = window
        self.result: AnalysisResult | None = None
        self.job: Job | None = None
        self._frame = 0
        self._bands: list = []
        lay = QtWidgets.QVBoxLayout(self)
        form = QtWidgets.QGridLayout()
        self.wing_edit = QtWidgets.QLineEdit()
        self.wing_edit.setPlaceholderText("wing definition JSON (docs/wing-definition.md)")
        browse = QtWidgets.QPushButton("…")
        browse.clicked.connect(self._browse_wing)
        self.cutoff_combo = QtWidgets.QComboBox()
        self.cutoff_combo.addItems(["auto (residual whiteness)", "fixed"])
        self.cutoff_spin = QtWidgets.QDoubleSpinBox()
        self.cutoff_spin.setRange(1.0, 100000.0)
        self.cutoff_spin.setValue(150.0)
        self.cutoff_spin.setSuffix(" Hz")
        self.mc_spin = QtWidgets.QSpinBox()
        self.mc_spin.setRange(0, 10000)
        self.mc_spin.setValue(0)
        self.mc_spin.setPrefix("Monte Carlo draws: ")
        self.mc_spin.setToolTip("0 = no error analysis; N >= 2 draws give +-2 SD bands")
        self.run_button = QtWidgets.QPushButton("Analyse")
        self.run_button.clicked.connect(self.run)
        form.addWidget(QtWidgets.QLabel("Wing"), 0, 0)
        form.addWidget(self.wing_edit, 0, 1)
        form.addWidget(browse, 0, 2)
        self.template_edit = QtWidgets.QLineEdit()
        self.template_edit.setPlaceholderText(
            "optional: wing template JSON (docs/wing-template.md);"
            " meshes and angles from the fitted template"
        )
        tbrowse = QtWidgets.QPushButton("…")
        tbrowse.clicked.connect(self._browse_template)
        form.addWidget(QtWidgets.QLabel("Template"), 2, 0)
        form.addWidget(self.template_edit, 2, 1)
        form.addWidget(tbrowse, 2, 2)
        form.addWidget(QtWidgets.QLabel("Cut-off"), 1, 0)
        # Two short rows, not one long one: the panel fits the width of the right-hand dock
        # column (its tab neighbour's), so showing it never narrows the camera views.
        row = QtWidgets.QHBoxLayout()
        row.addWidget(self.cutoff_combo, 1)
        row.addWidget(self.cutoff_spin)
        form.addLayout(row, 1, 1, 1, 2)
        row = QtWidgets.QHBoxLayout()
        row.addWidget(self.mc_spin, 1)
        row.addWidget(self.run_button)
        form.addLayout(row, 3, 1, 1, 2)
        lay.addLayout(form)
        self.summary = QtWidgets.QLabel("No analysis yet.")
        self.summary.setWordWrap(True)
        lay.addWidget(self.summary)
        # Plots.
        self.tabs = QtWidgets.QTabWidget()
        lay.addWidget(self.tabs, 1)
        self.span_plot = pg.PlotWidget(title="incidence along the wing")
        self.span_plot.setLabel("bottom", "spanwise station (fraction of wing length)")
        self.span_plot.setLabel("left", "incidence (deg)")
        self.span_plot.getAxis("bottom").enableAutoSIPrefix(False)
        w = QtWidgets.QWidget()
        wl = QtWidgets.QVBoxLayout(w)
        r = QtWidgets.QHBoxLayout()
        r.addWidget(QtWidgets.QLabel("t-hat"))
        self.t_hat_edit = QtWidgets.QLineEdit("0, 0.25, 0.5, 0.75")
        self.t_hat_edit.editingFinished.connect(self.refresh_plots)
        r.addWidget(self.t_hat_edit)
        wl.addLayout(r)
        wl.addWidget(self.span_plot, 1)
        self.tabs.addTab(scrolling(w, 2 * MIN_PLOT_HEIGHT), "vs station")
        self.time_plots = pg.GraphicsLayoutWidget()
        self.p_inc = self.time_plots.addPlot(row=0, col=0, title="incidence (deg)")
        self.p_twist = self.time_plots.addPlot(row=1, col=0, title="twist (deg)")
        self.p_camber = self.time_plots.addPlot(row=2, col=0, title="camber (% chord)")
        for p in (self.p_twist, self.p_camber):
            p.setXLink(self.p_inc)
        self.p_camber.setLabel("bottom", "time (s)")
        for p in (self.p_inc, self.p_twist, self.p_camber):
            p.getAxis("bottom").enableAutoSIPrefix(False)
        self._time_lines = [
            pg.InfiniteLine(angle=90, pen=pg.mkPen("#888", style=QtCore.Qt.PenStyle.DashLine))
            for _ in range(3)
        ]
        for p, ln in zip((self.p_inc, self.p_twist, self.p_camber), self._time_lines, strict=True):
            p.addItem(ln)
        w = QtWidgets.QWidget()
        wl = QtWidgets.QVBoxLayout(w)
        r = QtWidgets.QHBoxLayout()
        r.addWidget(QtWidgets.QLabel("stations"))
        self.stations_edit = QtWidgets.QLineEdit("0.1, 0.5, 0.9")
        self.stations_edit.editingFinished.connect(self.refresh_plots)
        r.addWidget(self.stations_edit)
        wl.addLayout(r)
        wl.addWidget(self.time_plots, 1)
        self.tabs.addTab(scrolling(w, 3 * MIN_PLOT_HEIGHT + 40), "vs time")
        self.filter_plots = pg.GraphicsLayoutWidget()
        self.p_cut = self.filter_plots.addPlot(row=0, col=0)
        set_legend_title(
            self.p_cut,
            "chosen cut-off per point",
            [("#e05252", "x"), ("#52b352", "y"), ("#5288e0", "z")],
        )
        self.p_cut.setLabel("left", "cut-off (Hz)")
        self.p_ac = self.filter_plots.addPlot(row=1, col=0, title="residual autocorrelation")
        self.p_ac.setLabel("bottom", "lag (frames)")
        w = QtWidgets.QWidget()
        wl = QtWidgets.QVBoxLayout(w)
        r = QtWidgets.QHBoxLayout()
        r.addWidget(QtWidgets.QLabel("choice"))
        self.choice_combo = QtWidgets.QComboBox()
        self.choice_combo.currentIndexChanged.connect(self._plot_autocorrelation)
        r.addWidget(self.choice_combo, 1)
        wl.addLayout(r)
        wl.addWidget(self.filter_plots, 1)
        self.tabs.addTab(scrolling(w, 2 * MIN_PLOT_HEIGHT + 40), "filter")
        self.mesh_view = _MeshView()
        self.tabs.addTab(self.mesh_view, "mesh")
        from wingdigitizer.gui.error_plots import ErrorPlots

        self.error_plots = ErrorPlots(window)  # figure 8 and RPE histograms (issue 14)
        self.tabs.addTab(scrolling(self.error_plots, 2 * MIN_PLOT_HEIGHT + 320), "errors")
        self.error_plots.reportChanged.connect(self._update_enabled)
        # body kinematics (issue 23): the body's angles and the wing's in the body frame
        self.body_plots = pg.GraphicsLayoutWidget()
        self.p_body = self.body_plots.addPlot(row=0, col=0, title="body angles (deg)")
        self.p_wbody = self.body_plots.addPlot(row=1, col=0, title="wing in the body frame (deg)")
        self.p_wbody.setXLink(self.p_body)
        self.p_wbody.setLabel("bottom", "time (s)")
        for p in (self.p_body, self.p_wbody):  # legends above the plots (`set_legend_title`)
            p.getAxis("bottom").enableAutoSIPrefix(False)
        self.tabs.addTab(self.body_plots, "body")
        # Save and export.
        row = QtWidgets.QHBoxLayout()
        self.save_plot_button = QtWidgets.QPushButton("Save plot…")
        self.save_plot_button.clicked.connect(self._save_plot_dialog)
        self.export_h5_button = QtWidgets.QPushButton("results.h5…")
        self.export_h5_button.clicked.connect(lambda: self._export_dialog("h5"))
        self.export_csv_button = QtWidgets.QPushButton("CSV…")
        self.export_csv_button.clicked.connect(lambda: self._export_dialog("csv"))
        self.export_mesh_button = QtWidgets.QPushButton("Meshes…")
        self.export_mesh_button.clicked.connect(lambda: self._export_dialog("mesh"))
        self.mesh_format = QtWidgets.QComboBox()
        self.mesh_format.addItems(["vtk", "ply", "obj"])
        row.addWidget(self.save_plot_button)
        row.addStretch(1)
        lay.addLayout(row)
        row = QtWidgets.QHBoxLayout()
        row.addWidget(QtWidgets.QLabel("Export"))
        row.addStretch(1)
        for b in (
            self.export_h5_button,
            self.export_csv_button,
            self.export_mesh_button,
            self.mesh_format,
        ):
            row.addWidget(b)
        lay.addLayout(row)
        self._update_enabled()

    # ------------------------------------------------------------ running
    def _browse_wing(self) -> None:
        from wingdigitizer._resources import resources_root

        start = str(resources_root() / "wings")
        path = messages.choose_open_file(
            self, "Wing definition", start=start, filter="Wing definition (*.json)"
        )
        if path:
            self.wing_edit.setText(path)

    def _browse_template(self) -> None:
        from wingdigitizer._resources import resources_root

        path = messages.choose_open_file(
            self,
            "Wing template",
            start=str(resources_root() / "templates"),
            filter="Wing template (*.json)",
        )
        if path:
            self.template_edit.setText(path)

    def cutoff(self) -> float | str:
        return "auto" if self.cutoff_combo.currentIndex() == 0 else float(self.cutoff_spin.value())

    def run(self) -> Job | None:
        """Analyse the window's session with the chosen wing and cut-off, in the background."""
        session = getattr(self.window, "session", None)
        if session is None:
            messages.error(self, "Analysis", "Open a project first.")
            return None
        try:
            wing = load_wing_definition(self.wing_edit.text().strip())
        except InputError as e:
            messages.error(self, "Analysis", str(e))
            return None
        template = None
        if self.template_edit.text().strip():
            from wingdigitizer.analysis.template import load_template

            try:
                template = load_template(self.template_edit.text().strip())
            except InputError as e:
                messages.error(self, "Analysis", str(e))
                return None
        n_mc = int(self.mc_spin.value())
        if n_mc == 1:
            messages.error(self, "Analysis", "Monte Carlo needs at least 2 draws (0 for none).")
            return None
        job = Job(
            f"Analysing {wing.name}",
            analyze_project,
            session,
            wing,
            cutoff=self.cutoff(),
            monte_carlo=n_mc,
            monte_carlo_workers=1,
            template=template,
        )
        job.succeeded.connect(lambda result: self._analysed(result, session))
        job.failed.connect(
            lambda exc, tb: messages.error(
                self, "Analysis failed", str(exc), "" if isinstance(exc, InputError) else tb
            )
        )
        self.job = job
        if self.window is not None and hasattr(self.window, "run_job"):
            return self.window.run_job(job)
        return job.start()

    def _analysed(self, result: AnalysisResult, session) -> None:
        """A run finished: show it if the window still shows the project it analysed."""
        if getattr(self.window, "session", None) is session:
            self.set_result(result)

    def session_changed(self) -> None:
        """The window shows another project (or none): drop the previous one's results."""
        if self.job is not None and not self.job.is_finished:
            self.job.cancel()
        self.job = None
        self.error_plots.session_changed()
        self.set_result(None)

    def set_result(self, result: AnalysisResult | None) -> None:
        """Show ``result`` (None clears)."""
        self.result = result
        if result is None:
            self.summary.setText("No analysis yet.")
        else:
            of = f" of {Path(result.source).name}" if result.source else ""
            lines = [
                f"<b>{result.wing.name}</b>{of}: {int(result.valid.sum())} of {result.n_frames} "
                f"frames measured; cut-off {result.cutoff_summary()}; "
                f"{len(result.timing.upstroke_starts)} upstroke starts"
            ]
            if result.template_fit is not None:
                dev = result.parameters["template"]["max_abs_area_deviation"]
                lines.append(
                    f"surfaces and angles from the fitted template "
                    f"{result.template_fit.template.name!r}"
                    + ("" if dev is None else f" (area kept to {100 * dev:.3f}%)")
                )
            if result.errors is not None:
                ws = result.errors.worst_sd()
                lines.append(
                    f"Monte Carlo ({result.errors.n_draws} draws, "
                    f"{result.errors.sigma_px:.2f} px): worst SD incidence "
                    f"{ws['incidence_sd']:.2f} deg, twist {ws['twist_sd']:.2f} deg, "
                    f"camber {ws['camber_sd']:.2f} pp; bands are +-2 SD"
                    + (
                        " (draws fitted the template)"
                        if result.parameters.get("monte_carlo_method") == "template"
                        else ""
                    )
                )
                if result.errors.analytic is not None:
                    wa = result.errors.worst_sd(analytic=True)
                    lines.append(
                        f"analytic (linearised point covariance): worst SD incidence "
                        f"{wa['incidence_sd']:.2f} deg, twist {wa['twist_sd']:.2f} deg, "
                        f"camber {wa['camber_sd']:.2f} pp"
                    )
            lines += [f"<span style='color:#e0b040'>{w}</span>" for w in result.warnings[:4]]
            if len(result.warnings) > 4:
                lines.append(f"... and {len(result.warnings) - 4} more warnings")
            self.summary.setText("<br>".join(lines))
            self.choice_combo.blockSignals(True)
            self.choice_combo.clear()
            self.choice_combo.addItems(list(result.filtered.choices))
            self.choice_combo.blockSignals(False)
        self._update_enabled()
        self.refresh_plots()
        self.resultChanged.emit()

    def _update_enabled(self) -> None:
        ok = self.result is not None
        for b in (
            self.save_plot_button,
            self.export_h5_button,
            self.export_csv_button,
            self.export_mesh_button,
        ):
            b.setEnabled(ok)
        if self.error_plots.report is not None:  # the errors tab can be saved on its own
            self.save_plot_button.setEnabled(True)

    # -------------------------------------------------------------- plots
    @staticmethod
    def _numbers(text: str) -> list[float]:
        out = []
        for part in text.replace(";", ",").split(","):
            try:
                out.append(float(part))
            except ValueError:
                continue
        return out

    def refresh_plots(self) -> None:
        r = self.result
        for p in (
            self.span_plot.getPlotItem(),
            self.p_inc,
            self.p_twist,
            self.p_camber,
            self.p_cut,
            self.p_body,
            self.p_wbody,
        ):
            for item in list(p.listDataItems()):
                p.removeItem(item)
            if p.legend is not None:
                p.legend.clear()
        for band in self._bands:
            self.span_plot.removeItem(band)
        self._bands = []
        set_legend_title(self.span_plot.getPlotItem(), "incidence along the wing")
        set_legend_title(self.p_inc, "incidence (deg)")
        if r is None:
            self.mesh_view.show_mesh(None, None)
            return
        keys = []
        for k, t in enumerate(self._numbers(self.t_hat_edit.text())[:8]):
            i = frame_at_t_hat(r, t)
            if i is None:
                continue
            c = _T_HAT_COLORS[k % len(_T_HAT_COLORS)]
            if r.errors is not None:  # the seed's figure 10: +-2 SD bands
                sd = np.nan_to_num(r.errors.incidence_sd[i])
                lo = self.span_plot.plot(r.stations, r.incidence[i] - 2 * sd, pen=None)
                hi = self.span_plot.plot(r.stations, r.incidence[i] + 2 * sd, pen=None)
                col = pg.mkColor(c)
                col.setAlpha(70)
                band = pg.FillBetweenItem(lo, hi, brush=pg.mkBrush(col))
                self.span_plot.addItem(band)
                self._bands.append(band)
            self.span_plot.plot(
                r.stations,
                r.incidence[i],
                pen=pg.mkPen(c, width=2),
                symbol="o",
                symbolBrush=c,
                symbolSize=6,
                name=f"t-hat {t:g} (frame {shown(int(r.frames[i]))})",
            )
            keys.append((c, f"t-hat {t:g} (frame {shown(int(r.frames[i]))})"))
        set_legend_title(self.span_plot.getPlotItem(), "incidence along the wing", keys, 2)
        keys = []
        sts = self._numbers(self.stations_edit.text())
        for k, s in enumerate(sts[:5]):
            j = int(np.argmin(np.abs(r.stations - s)))
            c = _STATION_COLORS[k % len(_STATION_COLORS)]
            pen = pg.mkPen(c, width=2)
            self.p_inc.plot(
                r.time_s,
                r.incidence[:, j],
                pen=pen,
                name=f"s = {r.stations[j]:g}",
                connect="finite",
            )
            self.p_twist.plot(r.time_s, r.twist[:, j], pen=pen, connect="finite")
            self.p_camber.plot(r.time_s, r.camber[:, j], pen=pen, connect="finite")
            keys.append((c, f"s = {r.stations[j]:g}"))
        set_legend_title(self.p_inc, "incidence (deg)", keys, 5)
        names = list(r.point_names)
        cut = r.filtered.cutoff_hz
        x = np.arange(len(names))
        for a, (sym, col) in enumerate((("o", "#e05252"), ("s", "#52b352"), ("t", "#5288e0"))):
            ok = np.isfinite(cut[:, a])
            self.p_cut.plot(x[ok], cut[ok, a], pen=None, symbol=sym, symbolBrush=col, symbolSize=6)
        self._plot_body(r)
        ax = self.p_cut.getAxis("bottom")
        step = max(1, len(names) // 6)  # names readable in the dock's width
        ax.setTicks([[(i, names[i]) for i in range(0, len(names), step)]])
        self._plot_autocorrelation()
        self.set_frame(self._frame)

    def _plot_body(self, r: AnalysisResult) -> None:
        """Body pitch, yaw, bank and the wing's stroke, deviation, pitch against time."""
        if r.body is None:
            set_legend_title(
                self.p_body, "body angles: give the wing definition's three-point 'body'"
            )
            set_legend_title(self.p_wbody, "wing in the body frame (deg)")
            return
        cols = ("#e05252", "#52b352", "#5288e0")
        body = (("pitch", r.body.pitch_deg), ("yaw", r.body.yaw_deg), ("bank", r.body.bank_deg))
        for (name, y), c in zip(body, cols, strict=True):
            self.p_body.plot(r.time_s, y, pen=pg.mkPen(c, width=2), name=name, connect="finite")
        set_legend_title(
            self.p_body,
            "body angles (deg)",
            [(c, n) for (n, _), c in zip(body, cols, strict=True)],
        )
        wing = ("stroke", "stroke_deg"), ("deviation", "deviation_deg"), ("pitch", "pitch_deg")
        for (name, key), c in zip(wing, cols, strict=True):
            self.p_wbody.plot(
                r.time_s, r.wing_angles[key], pen=pg.mkPen(c, width=2), name=name, connect="finite"
            )
        set_legend_title(
            self.p_wbody,
            "wing in the body frame (deg)",
            [(c, n) for (n, _), c in zip(wing, cols, strict=True)],
        )

    def _plot_autocorrelation(self, *_args) -> None:
        p = self.p_ac
        p.clear()
        if p.legend is not None:
            p.legend.clear()
        r = self.result
        label = self.choice_combo.currentText()
        if r is None or label not in r.filtered.choices:
            return
        ch = r.filtered.choices[label]
        lags = np.arange(1, len(ch.autocorrelation) + 1)
        p.plot(
            lags,
            ch.autocorrelation,
            pen=pg.mkPen("#f0a030", width=2),
            symbol="o",
            symbolSize=5,
            name=f"residual at {ch.cutoff_hz:.1f} Hz",
        )
        p.plot(
            lags,
            ch.white_autocorrelation,
            pen=pg.mkPen("#cccccc", width=1),
            name="white noise's residual",
        )
        for sgn in (-1, 1):
            p.plot(
                lags,
                ch.white_autocorrelation + sgn * ch.band,
                pen=pg.mkPen("#888888", style=QtCore.Qt.PenStyle.DashLine),
            )
        set_legend_title(
            p,
            f"residual autocorrelation: {label}, {ch.cutoff_hz:.1f} Hz"
            + ("" if ch.white else " (never white)"),
            [
                ("#f0a030", f"residual at {ch.cutoff_hz:.1f} Hz"),
                ("#cccccc", "white noise's residual"),
                ("#888888", "its 95 % band (dashed)"),
            ],
            2,
        )

    def set_frame(self, frame: int) -> None:
        """Follow the window's current frame: time cursors and the mesh."""
        self._frame = int(frame)
        r = self.result
        if r is None:
            return
        hit = np.flatnonzero(r.frames == self._frame)
        t = self._frame / r.fps
        for ln in self._time_lines:
            ln.setValue(t)
        if len(hit):
            i = int(hit[0])
            lo, hi = self.color_limits()
            self.mesh_view.show_mesh(r.mesh(i), r.mesh_incidence(i), (lo, hi))
            self.mesh_view.notice.setText(
                (
                    self.mesh_view.notice.text().split(" | ")[0] + " | "
                    if not self.mesh_view.gl_available
                    else ""
                )
                + f"frame {shown(self._frame)}: coloured by local incidence, blue {lo:.0f} deg to red "
                f"{hi:.0f} deg"
            )
            if self.mesh_view.gl_available:
                self.mesh_view.notice.setVisible(True)
        else:
            self.mesh_view.show_mesh(None, None)

    def color_limits(self) -> tuple[float, float]:
        """Incidence range (deg) of the mesh colours: the result's whole range, so that
        colours compare between frames."""
        r = self.result
        if r is None or not np.isfinite(r.incidence).any():
            return -90.0, 90.0
        lo, hi = np.nanmin(r.incidence), np.nanmax(r.incidence)
        return float(np.floor(lo / 5) * 5), float(np.ceil(hi / 5) * 5 + (5 if hi == lo else 0))

    # ------------------------------------------------------- save, export
    def current_plot_item(self):
        """The graphics item of the visible tab (for saving)."""
        i = self.tabs.currentIndex()
        return [
            self.span_plot.getPlotItem(),
            self.time_plots.ci,
            self.filter_plots.ci,
            self.mesh_view.layout_widget.ci,
            self.error_plots.plots.ci,
            self.body_plots.ci,
        ][i]

    def save_plot(self, path: str | os.PathLike) -> Path:
        """Save the visible plot as PNG or SVG (by the extension)."""
        import pyqtgraph.exporters as ex

        path = Path(path)
        item = self.current_plot_item()
        if path.suffix.lower() == ".svg":
            # pyqtgraph 0.14's SVGExporter cannot parse the path syntax of recent Qt SVG
            # output; Qt's own generator draws the same scene.
            from PySide6 import QtSvg

            scene = item.scene()
            rect = item.sceneBoundingRect()
            gen = QtSvg.QSvgGenerator()
            gen.setFileName(str(path))
            gen.setSize(QtCore.QSize(int(rect.width()), int(rect.height())))
            gen.setViewBox(QtCore.QRectF(0, 0, rect.width(), rect.height()))
            gen.setTitle(f"wingdigitizer: {self.tabs.tabText(self.tabs.currentIndex())}")
            painter = QtGui.QPainter(gen)
            try:
                scene.render(painter, QtCore.QRectF(0, 0, rect.width(), rect.height()), rect)
            finally:
                painter.end()
            if not path.is_file():
                raise InputError("could not write the SVG file", path=path)
            return path
        if path.suffix.lower() == ".png":
            e = ex.ImageExporter(item)
            e.parameters()["width"] = max(800, int(item.boundingRect().width()))
        else:
            raise InputError("plots are saved as .png or .svg", path=path)
        e.export(str(path))
        return path

    def _save_plot_dialog(self) -> None:
        path = messages.choose_save_file(
            self, "Save plot", start="plot.png", filter="PNG (*.png);;SVG (*.svg)"
        )
        if path:
            try:
                self.save_plot(path)
            except (InputError, OSError) as e:
                messages.error(self, "Save plot", str(e))

    def export(self, kind: str, path: str | os.PathLike) -> Job | None:
        """Write results.h5 (``h5``), the CSV (``csv``) or the meshes (``mesh``, a folder) in
        the background."""
        from wingdigitizer.analysis.export import (
            write_kinematics_csv,
            write_meshes,
            write_results_h5,
        )

        r = self.result
        if r is None:
            return None
        if kind == "h5":
            job = Job(f"Writing {Path(path).name}", write_results_h5, r, path)
        elif kind == "csv":
            job = Job(
                f"Writing {Path(path).name}", write_kinematics_csv, r, path, pass_callbacks=False
            )
        else:
            job = Job("Writing meshes", write_meshes, r, path, self.mesh_format.currentText())
        job.failed.connect(lambda exc, tb: messages.error(self, "Export failed", str(exc)))
        if self.window is not None and hasattr(self.window, "run_job"):
            return self.window.run_job(job)
        return job.start()

    def _export_dialog(self, kind: str) -> None:
        if kind == "mesh":
            path = messages.choose_directory(self, "Folder for the meshes")
        else:
            name, filt = (
                ("results.h5", "HDF5 (*.h5)") if kind == "h5" else ("kinematics.csv", "CSV (*.csv)")
            )
            path = messages.choose_save_file(self, "Export", start=name, filter=filt)
        if path:
            self.export(kind, path)


def _analyse_wing(window) -> None:
    """Analysis > Analyse wing: show the panel, ask for the wing definition if none, run."""
    panel, dock = window.analysis_panel, window.analysis_dock
    dock.show()
    dock.raise_()
    if not panel.wing_edit.text().strip():
        panel._browse_wing()
    if panel.wing_edit.text().strip():
        panel.run()


def install_analysis(window) -> AnalysisPanel:
    """Add the Analysis menu and dock to ``window`` (a `MainWindow`); returns the panel."""
    from wingdigitizer.gui.actions import ActionSpec, has_session

    panel = AnalysisPanel(window)
    dock = window.add_dock("Analysis", panel, "right", "analysisDock")
    # A tab beside the selected point's panel, not a fourth panel in the right column: there
    # its plots were 40-80 px tall and the views shrank (issue 19). Float it to see both.
    info = getattr(window, "info_dock", None)
    if info is not None:
        window.tabifyDockWidget(info, dock)
    dock.hide()
    window.analysis_panel = panel
    window.analysis_dock = dock
    window.add_action(
        ActionSpec(
            "analyse",
            "Analyse wing…",
            _analyse_wing,
            tip="Filter the 3D points, fit the wing surface, measure incidence, twist and camber "
            "(in the background)",
            menu="&Analysis",
            section="run",
            enabled=has_session,
            target="window",
        )
    )
    if hasattr(window, "sessionChanged"):
        window.sessionChanged.connect(panel.session_changed)
    nav = getattr(window, "nav", None)
    if nav is not None and hasattr(nav, "frameChanged"):
        nav.frameChanged.connect(panel.set_frame)
    from wingdigitizer.gui.template_overlay import install_template_overlay

    install_template_overlay(window)  # Analysis > Show fitted template (issue 14)
    return panel
