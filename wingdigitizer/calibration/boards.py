"""Chessboard and ChArUco calibration targets, found in images by OpenCV.

A chessboard's inner corners are found with ``cv2.findChessboardCornersSB``
(the whole board must be in view; its corner order has the board's 180 degree
ambiguity, which the pipeline resolves across cameras as for dot grids). A
ChArUco board's corners are found with ``cv2.aruco.CharucoDetector``: every
corner carries its id, so partial views (a board cut by the image's edge, or
half hidden) are fine and there is no ambiguity.

Both give a `TargetObservations` of a planar grid of corners in row-major order
(`wingdigitizer.calibration.observations.grid_points`: corner (r, c) at
``(c * square, r * square, 0)`` mm), the same input as dot grids, so that the
same adjustment, outlier handling and report follow (`calibrate_boards`).

This module detects and labels; it does not adjust.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wingdigitizer.calibration.observations import TargetObservations, grid_points
from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)

__all__ = [
    "ChArUcoBoard",
    "Chessboard",
    "calibrate_boards",
    "detect_board_images",
]

#: Fewest corners of a ChArUco view that is used (a homography needs 4; the initial
#: estimate needs a few more to be stable).
MIN_CHARUCO_CORNERS = 8


@dataclass(frozen=True)
class Chessboard:
    """A chessboard of ``rows`` x ``cols`` inner corners, ``square`` mm apart."""

    rows: int
    cols: int
    square: float

    def __post_init__(self) -> None:
        if self.rows < 2 or self.cols < 2:
            raise InputError(
                f"a chessboard needs at least 2 x 2 inner corners, got {self.rows}x{self.cols}"
            )
        if not self.square > 0:
            raise InputError(f"the chessboard's square size must be > 0 mm, got {self.square}")

    @property
    def grid_shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    @property
    def n_points(self) -> int:
        return self.rows * self.cols

    def points_mm(self) -> np.ndarray:
        return grid_points(self.rows, self.cols, self.square)[0]

    def describe(self) -> dict:
        return {
            "kind": "chessboard",
            "inner_corners": [self.rows, self.cols],
            "square_mm": self.square,
        }

    def detect(self, img: np.ndarray) -> tuple[np.ndarray | None, str]:
        """Corner pixels (n_points, 2) in row-major order, or None and why not."""
        import cv2

        img8 = _as_uint8(img)
        flags = cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE
        ok, corners = cv2.findChessboardCornersSB(img8, (self.cols, self.rows), flags=flags)
        if not ok or corners is None or len(corners) != self.n_points:
            return None, (
                f"no {self.rows}x{self.cols} chessboard found (all inner corners must be in view)"
            )
        return self.refine(img8, corners.reshape(-1, 2)), ""

    def refine(self, img8: np.ndarray, corners: np.ndarray) -> np.ndarray:
        """The corners (n_points, 2) refined by ``cv2.cornerSubPix`` (float64).

        ``findChessboardCornersSB``'s corners are biased at the board's border (up to 1.2 px
        in the first and last columns of OpenCV's own sample, where the calibration then
        rejected them as outliers): its fit reaches over the border squares. cornerSubPix's
        gradient fit is local: its half-window is a quarter of the view's smallest spacing
        between neighbouring corners (at least 2 px), so that it never reaches a neighbour's
        edges, and it adapts to the board's size in the image.
        """
        import cv2

        g = corners.reshape(self.rows, self.cols, 2).astype(float)
        gaps = [np.linalg.norm(np.diff(g, axis=ax), axis=-1) for ax in (0, 1) if g.shape[ax] > 1]
        d = min(float(x.min()) for x in gaps) if gaps else 8.0
        w = max(2, int(round(0.25 * d)))
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
        out = cv2.cornerSubPix(
            img8, corners.reshape(-1, 1, 2).astype(np.float32), (w, w), (-1, -1), crit
        )
        return out.reshape(-1, 2).astype(float)


@dataclass(frozen=True)
class ChArUcoBoard:
    """An OpenCV ChArUco board of ``squares_y`` x ``squares_x`` squares.

    Parameters
    ----------
    squares_y, squares_x : int
        Squares per column and per row (OpenCV's ``CharucoBoard((squares_x, squares_y))``);
        the board has (squares_y - 1) x (squares_x - 1) inner corners.
    square, marker : float
        Square and marker side, mm.
    dictionary : str
        OpenCV's predefined ArUco dictionary, e.g. ``DICT_4X4_50``, ``DICT_5X5_100``.
    legacy : bool
        Boards made with OpenCV before 4.6 (``setLegacyPattern``) with an even number of rows.
    """

    squares_y: int
    squares_x: int
    square: float
    marker: float
    dictionary: str = "DICT_4X4_50"
    legacy: bool = False

    def __post_init__(self) -> None:
        import cv2

        if self.squares_y < 3 or self.squares_x < 3:
            raise InputError(
                f"a ChArUco board needs at least 3 x 3 squares, got "
                f"{self.squares_y}x{self.squares_x}"
            )
        if not (self.square > 0 and 0 < self.marker < self.square):
            raise InputError(
                f"ChArUco sizes must satisfy 0 < marker < square, got marker "
                f"{self.marker} mm, square {self.square} mm"
            )
        if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
            known = [n for n in dir(cv2.aruco) if n.startswith("DICT_")]
            raise InputError(
                f"unknown ArUco dictionary {self.dictionary!r}; choose one of "
                f"{', '.join(known[:8])}, ..."
            )

    @property
    def grid_shape(self) -> tuple[int, int]:
        return (self.squares_y - 1, self.squares_x - 1)

    @property
    def n_points(self) -> int:
        return (self.squares_y - 1) * (self.squares_x - 1)

    def points_mm(self) -> np.ndarray:
        return grid_points(*self.grid_shape, self.square)[0]

    def describe(self) -> dict:
        return {
            "kind": "charuco",
            "squares": [self.squares_y, self.squares_x],
            "square_mm": self.square,
            "marker_mm": self.marker,
            "dictionary": self.dictionary,
            "legacy": self.legacy,
        }

    def opencv_board(self):
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        board = cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), float(self.square), float(self.marker), d
        )
        if self.legacy:
            board.setLegacyPattern(True)
        return board

    def detect(self, img: np.ndarray, detector=None) -> tuple[np.ndarray | None, str]:
        """Corner pixels (n_points, 2), NaN for corners not found, or None and why not.

        Corner id ``i`` of OpenCV's board is corner (i // (squares_x - 1), i % (squares_x - 1)).
        """
        import cv2

        if detector is None:
            detector = cv2.aruco.CharucoDetector(self.opencv_board())
        corners, ids, _, marker_ids = detector.detectBoard(_as_uint8(img))
        n = 0 if ids is None else len(ids)
        if n < MIN_CHARUCO_CORNERS:
            m = 0 if marker_ids is None else len(marker_ids)
            return None, (
                f"{n} ChArUco corners found from {m} markers (need "
                f"{MIN_CHARUCO_CORNERS}); check --dictionary, the board size and "
                "--legacy-charuco"
            )
        uv = np.full((self.n_points, 2), np.nan)
        ids = ids.reshape(-1)
        if ids.max() >= self.n_points:
            return None, f"corner id {int(ids.max())} does not exist on this board (wrong size?)"
        uv[ids] = corners.reshape(-1, 2)
        # A view whose corners lie on one line (one row of markers) has no homography.
        p = self.points_mm()[ids, :2]
        if np.linalg.matrix_rank(p - p.mean(0), tol=1e-6 * self.square) < 2:
            return None, "the ChArUco corners found lie on one line"
        return uv, ""


def _as_uint8(img: np.ndarray) -> np.ndarray:
    if img.dtype == np.uint8:
        return img
    top = float(img.max()) or 1.0
    return np.clip(img.astype(float) * (255.0 / top), 0, 255).astype(np.uint8)


def detect_board_images(
    camera_dirs: Sequence[str | os.PathLike],
    board: Chessboard | ChArUcoBoard,
    *,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> tuple[TargetObservations, list[tuple[int, int, str]]]:
    """Find the board in every image of every camera folder.

    Images are read and searched in two threads (OpenCV releases the GIL) and taken
    in camera and file order, so that messages and errors keep that order.

    Returns
    -------
    observations : TargetObservations
    skipped : list of (camera, instant, reason)
    """
    from wingdigitizer.calibration.image_detection import _camera_names, list_image_sets, read_image

    names, files = list_image_sets(camera_dirs)
    cams = _camera_names(camera_dirs)
    nc, ni = len(cams), len(names)
    uv = np.full((nc, ni, board.n_points, 2), np.nan)
    skipped: list[tuple[int, int, str]] = []
    sizes: dict[int, tuple[int, int]] = {}  # camera -> its images' size, px
    first: dict[int, Path] = {}  # camera -> the image that size is from
    sources = {(cams[k], names[i]): str(files[k][i]) for k in range(nc) for i in range(ni)}

    def one(f):
        img = read_image(f)
        return (img.shape[1], img.shape[0]), *board.detect(img)

    jobs = [(k, i) for k in range(nc) for i in range(ni)]
    with ThreadPoolExecutor(max_workers=max(1, min(2, os.cpu_count() or 1))) as pool:
        futures = [pool.submit(one, files[k][i]) for k, i in jobs]
        try:
            for done, ((k, i), fut) in enumerate(zip(jobs, futures, strict=True), start=1):
                check_cancel(cancel)
                size, found, reason = fut.result()
                f = files[k][i]
                known = sizes.get(k)
                if known is None:
                    sizes[k], first[k] = size, f
                elif size != known:
                    raise InputError(
                        f"images of different sizes in one camera folder: {first[k].name} is "
                        f"{known[0]}x{known[1]} but {f.name} is {size[0]}x{size[1]}",
                        path=f.parent,
                    )
                if found is None:
                    skipped.append((k, i, reason))
                    report_progress(
                        progress, done / len(jobs), f"{cams[k]} {f.name}: skipped: {reason}"
                    )
                    continue
                uv[k, i] = found
                n = int(np.isfinite(found[:, 0]).sum())
                report_progress(
                    progress,
                    done / len(jobs),
                    f"{cams[k]} {f.name}: {n} of {board.n_points} corners",
                )
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
    obs = TargetObservations(
        tuple(cams),
        tuple(sizes[k] for k in range(nc)),
        tuple(names),
        board.points_mm(),
        uv,
        grid_shape=board.grid_shape,
        sources=sources,
    )
    return obs, skipped


def calibrate_boards(
    camera_dirs: Sequence[str | os.PathLike],
    board: Chessboard | ChArUcoBoard,
    *,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
    **kw,
):
    """Calibrate a rig from folders of chessboard or ChArUco images, one folder per camera.

    Images with the same name in different folders were taken at the same instant.
    ``**kw`` goes to `wingdigitizer.calibration.pipeline.calibrate_observations`
    (distortion, aspect, holdout, origin_grid, ...). A ChArUco board's corners carry
    their ids, so its labelling symmetry is not searched.

    Returns
    -------
    wingdigitizer.calibration.pipeline.CalibrationResult

    Examples
    --------
    >>> from wingdigitizer.calibration.boards import Chessboard, calibrate_boards
    >>> res = calibrate_boards(["left"], Chessboard(6, 9, 25.0), distortion="brown")  # doctest: +SKIP
    >>> res.rig["left"].principal_distance  # doctest: +SKIP
    535.9...
    """
    from wingdigitizer.calibration.pipeline import _sub, calibrate_observations

    report_progress(progress, 0.0, f"finding the {board.describe()['kind']} in the images")
    obs, skipped = detect_board_images(
        camera_dirs, board, progress=_sub(progress, 0.0, 0.5), cancel=cancel
    )
    desc = {
        "kind": f"{board.describe()['kind']} images",
        "folders": [str(d) for d in camera_dirs],
        "board": board.describe(),
    }
    if isinstance(board, ChArUcoBoard):
        kw.setdefault("resolve_symmetry", False)
    return calibrate_observations(
        obs,
        skipped=skipped,
        input_description=desc,
        progress=_sub(progress, 0.5, 1.0),
        cancel=cancel,
        **kw,
    )
