"""The calibration target: a flat glass plate with a square lattice of circular dots.

Walker, Thomas & Taylor (2009, sections 2.4 and 3.2.1) calibrate from images of
back-lit glass grids of black dots: 22 x 22 dots of 1 mm diameter at 2 mm pitch
(locust set-up) and 18 x 18 dots of 0.75 mm at 1.5 mm pitch (hoverfly set-up).

Grid frame (mm): the plate is the plane z = 0, dot (row r, column c) is at
``(c * pitch, r * pitch, 0)``, so columns run along grid +x and rows along grid
+y. Flat arrays over the dots are in row-major order: dot (r, c) has flat index
``r * cols + c``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wingdigitizer.errors import InputError

__all__ = ["DotGrid", "LOCUST_GRID", "HOVERFLY_GRID"]


@dataclass(frozen=True)
class DotGrid:
    """A rows x cols lattice of circular dots on a plane.

    Parameters
    ----------
    rows, cols : int
        Number of dot rows (along grid +y) and columns (along grid +x), each >= 2.
    pitch_mm : float
        Centre-to-centre spacing of neighbouring dots, mm.
    dot_diameter_mm : float
        Diameter of each dot, mm; must be smaller than the pitch.
    """

    rows: int
    cols: int
    pitch_mm: float
    dot_diameter_mm: float

    def __post_init__(self) -> None:
        for name in ("rows", "cols"):
            v = getattr(self, name)
            if int(v) != v or int(v) < 2:
                raise InputError(f"DotGrid: {name} must be an integer >= 2, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in ("pitch_mm", "dot_diameter_mm"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise InputError(f"DotGrid: {name} must be finite and > 0, got {v!r}")
            object.__setattr__(self, name, v)
        if self.dot_diameter_mm >= self.pitch_mm:
            raise InputError(
                f"DotGrid: dot diameter {self.dot_diameter_mm} mm must be smaller than "
                f"the pitch {self.pitch_mm} mm (the dots would touch)"
            )

    @property
    def n_dots(self) -> int:
        """Number of dots, ``rows * cols``."""
        return self.rows * self.cols

    @property
    def is_square(self) -> bool:
        """True when ``rows == cols`` (then the grid has 8 symmetries, otherwise 4)."""
        return self.rows == self.cols

    @property
    def dot_radius_mm(self) -> float:
        """Dot radius, mm."""
        return 0.5 * self.dot_diameter_mm

    @property
    def size_mm(self) -> tuple[float, float]:
        """(width, height) between the outermost dot centres, mm."""
        return ((self.cols - 1) * self.pitch_mm, (self.rows - 1) * self.pitch_mm)

    @property
    def centre_mm(self) -> np.ndarray:
        """The centre (3,) of the dot lattice in the grid frame, mm."""
        w, h = self.size_mm
        return np.array([0.5 * w, 0.5 * h, 0.0])

    def row_index(self) -> np.ndarray:
        """Row index (rows*cols,) int of each dot, in flat (row-major) order."""
        return np.repeat(np.arange(self.rows), self.cols)

    def col_index(self) -> np.ndarray:
        """Column index (rows*cols,) int of each dot, in flat (row-major) order."""
        return np.tile(np.arange(self.cols), self.rows)

    def labels(self) -> np.ndarray:
        """(row, col) labels (rows*cols, 2) int of each dot, in flat order."""
        return np.stack([self.row_index(), self.col_index()], axis=1)

    def flat_index(self, row: np.ndarray | int, col: np.ndarray | int) -> np.ndarray:
        """Flat index ``row * cols + col`` (same shape as the inputs)."""
        return np.asarray(row) * self.cols + np.asarray(col)

    def points_mm(self) -> np.ndarray:
        """Dot centres (rows*cols, 3) in the grid frame, mm; dot (r, c) at (c*pitch, r*pitch, 0)."""
        p = self.pitch_mm
        return np.stack(
            [self.col_index() * p, self.row_index() * p, np.zeros(self.n_dots)], axis=1
        ).astype(float)


#: The locust grid of the paper: 22 x 22 dots, 1 mm diameter, 2 mm pitch.
LOCUST_GRID = DotGrid(22, 22, 2.0, 1.0)
#: The hoverfly grid of the paper: 18 x 18 dots, 0.75 mm diameter, 1.5 mm pitch.
HOVERFLY_GRID = DotGrid(18, 18, 1.5, 0.75)
