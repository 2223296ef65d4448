"""Plot legends as the plot's title lines: coloured squares above the plot, never over a curve.

pyqtgraph's `LegendItem` sits inside the view box, where in a narrow dock it hides the curves
(issue 19: the Analysis dock's plots). `set_legend_title` writes the legend under the title
instead and makes the title row as tall as its lines.
"""

from __future__ import annotations

import pyqtgraph as pg

__all__ = ["legend_title", "set_legend_title"]


def legend_title(title: str, entries, per_line: int = 3) -> str:
    """A plot title with its legend below it: ``entries`` (colour, text) as coloured squares,
    ``per_line`` to a line, above the plot, where no legend box can hide a curve."""
    keys = [f"<span style='color:{c}; font-size:8pt'>&#9632;&nbsp;{t}</span>" for c, t in entries]
    lines = ["&nbsp;&nbsp; ".join(keys[i : i + per_line]) for i in range(0, len(keys), per_line)]
    return "<br>".join([title, *lines])


def set_legend_title(plot: pg.PlotItem, title: str, entries=(), per_line: int = 3) -> None:
    """`legend_title` as ``plot``'s title, its row as tall as its lines (pyqtgraph fixes the
    title row at 30 px, one line)."""
    text = legend_title(title, entries, per_line)
    plot.setTitle(text)
    h = 30 + 15 * text.count("<br>")  # 8pt legend lines
    plot.titleLabel.setMaximumHeight(h)
    plot.layout.setRowFixedHeight(0, h)
