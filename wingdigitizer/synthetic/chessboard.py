"""Known-truth single-camera chessboard sessions: a wide-angle lens and many board views.

`wide_angle_camera` is a camera with a 100 degree horizontal field of view and
strong barrel distortion in OpenCV's rational model (the lens that Brown's
polynomial cannot follow); `chessboard_views` draws board poses that fill the
image, corners to the edges (a corner that falls outside the image is unseen,
as in a partial ChArUco view), and returns the noisy corner pixels as
`TargetObservations`. `render_board` draws a pinhole image of a board picture
(chessboard or ChArUco, from OpenCV) for the detection tests.

This module does not calibrate.
"""

from __future__ import annotations

import numpy as np

from wingdigitizer.calibration.observations import TargetObservations, grid_points
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rotation import matrix_to_rodrigues, rodrigues_to_matrix

__all__ = ["chessboard_views", "render_board", "wide_angle_camera"]

#: Rational distortion of `wide_angle_camera`: k1, k2, k3, p1, p2, k4, k5, k6 (OpenCV's values
#: for a ~100 degree lens are of this kind: a numerator and a denominator that nearly cancel).
WIDE_ANGLE_DISTORTION = (0.3, 0.01, 0.0, 2e-4, -1e-4, 1.0, 0.05, 0.0)


def wide_angle_camera(
    image_size=(1600, 1200), fov_deg: float = 100.0, distortion=WIDE_ANGLE_DISTORTION
) -> Camera:
    """A camera at the origin, looking along +z, whose image is ``fov_deg`` wide (horizontal).

    The principal distance is chosen so that the image's left and right edges are at
    +-fov/2 through the rational distortion `WIDE_ANGLE_DISTORTION`.
    """
    w, h = image_size
    d = np.array(distortion, float)
    x = np.tan(np.radians(fov_deg / 2))  # normalized undistorted radius at the edge
    probe = Camera("probe", image_size, 1.0, np.zeros(3), np.zeros(3), distortion=d)
    xd = probe.distort_normalized(np.array([x, 0.0]))[0] - probe.principal_point[0]
    c = ((w - 1) / 2) / xd
    return Camera(
        "wide",
        image_size,
        c,
        np.zeros(3),
        np.zeros(3),
        principal_point=((w - 1) / 2 + 3.2, (h - 1) / 2 - 2.1),
        distortion=d,
    )


def chessboard_views(
    camera: Camera,
    rows: int,
    cols: int,
    square: float,
    n_views: int,
    rng: np.random.Generator,
    *,
    noise: float = 0.1,
    distance=(250.0, 600.0),
    max_tilt_deg: float = 50.0,
    min_seen: int = 30,
) -> TargetObservations:
    """Noisy corner pixels of ``n_views`` random poses of a rows x cols corner board.

    Board centres are spread over the whole field of view (so that corners reach the
    edges and corners of the image); corners outside the image or behind the camera are
    NaN. Views with fewer than ``min_seen`` corners are drawn again.

    Returns
    -------
    TargetObservations
        One camera, ``n_views`` instants, points in row-major order (`grid_points`).
    """
    pts, _ = grid_points(rows, cols, square)
    centre = pts.mean(0)
    w, h = camera.image_size
    uv = np.full((1, n_views, len(pts), 2), np.nan)
    i = 0
    while i < n_views:
        # A direction through a random pixel (so the board covers the image evenly).
        pix = rng.uniform([-0.5, -0.5], [w - 0.5, h - 0.5])
        ray = camera.rays(pix)
        depth = rng.uniform(*distance)
        target = camera.perspective_centre + depth * ray
        # Board normal: towards the camera, tilted up to max_tilt.
        n = -ray
        axis = np.cross(n, rng.normal(size=3))
        axis /= np.linalg.norm(axis)
        tilt = np.radians(rng.uniform(10.0, max_tilt_deg))
        Rt = rodrigues_to_matrix(axis * tilt)
        z = Rt @ n
        x = np.cross(rng.normal(size=3), z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z], 1)  # board axes in the object frame
        t = target - R @ centre
        X = pts @ R.T + t
        p = camera.project(X)
        p[~camera.in_image(p)] = np.nan
        seen = np.isfinite(p).all(-1)
        if seen.sum() < min_seen:
            continue
        uv[0, i, seen] = p[seen] + rng.normal(0.0, noise, size=(int(seen.sum()), 2))
        i += 1
    return TargetObservations(
        [camera.name],
        [camera.image_size],
        [f"view{i + 1:03d}" for i in range(n_views)],
        pts,
        uv,
        grid_shape=(rows, cols),
    )


def render_board(
    board_image: np.ndarray,
    board_size_mm: tuple[float, float],
    camera: Camera,
    rvec,
    tvec,
    *,
    background: int = 128,
    blur: float = 0.7,
    oversample: int = 3,
) -> np.ndarray:
    """A grey uint8 image of a flat board picture seen by a pinhole ``camera``.

    Parameters
    ----------
    board_image : ndarray (H_b, W_b), uint8
        The board as printed (e.g. ``cv2.aruco.CharucoBoard.generateImage``); its pixel
        (0, 0) corner is the board's origin, x along its columns.
    board_size_mm : (width, height)
        Physical size of ``board_image``.
    rvec, tvec
        Board pose, ``X = R(rvec) P + tvec`` (mm, camera frame of ``camera`` at the origin).
    blur : float
        Gaussian sigma (px) of the optics.

    oversample : int
        The warp is made at this many times the resolution and averaged down (pixel area
        sampling; a plain warp aliases the edges of a tilted board by ~0.5 px).

    Lens distortion is ignored (a homography warp).
    """
    import cv2

    hb, wb = board_image.shape[:2]
    sx, sy = board_size_mm[0] / wb, board_size_mm[1] / hb
    # Board pixel centre (j, i) is at ((j + 0.5) sx, (i + 0.5) sy) mm.
    S = np.array([[sx, 0, 0.5 * sx], [0, sy, 0.5 * sy], [0, 0, 1.0]])
    R = rodrigues_to_matrix(np.asarray(rvec, float))
    o = int(oversample)
    # High-resolution pixel centres: u_h = o (u + 0.5) - 0.5.
    up = np.array([[o, 0, (o - 1) / 2], [0, o, (o - 1) / 2], [0, 0, 1.0]])
    H = up @ camera.K @ np.column_stack([R[:, 0], R[:, 1], np.asarray(tvec, float)]) @ S
    w, h = camera.image_size
    img = cv2.warpPerspective(
        board_image,
        H,
        (w * o, h * o),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=background,
    )
    if o > 1:
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    return img


def board_pose_facing(
    camera: Camera,
    centre_mm,
    distance: float,
    tilt_deg: float,
    tilt_axis_deg: float,
    spin_deg: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(rvec, tvec) of a board whose centre ``centre_mm`` (board frame) is ``distance`` in front.

    The board faces the camera, tilted ``tilt_deg`` about an in-plane axis at
    ``tilt_axis_deg``, spun ``spin_deg`` about its normal.
    """
    a = np.radians(tilt_axis_deg)
    tilt = rodrigues_to_matrix(np.radians(tilt_deg) * np.array([np.cos(a), np.sin(a), 0.0]))
    spin = rodrigues_to_matrix(np.radians(spin_deg) * np.array([0.0, 0.0, 1.0]))
    R = tilt @ spin
    t = np.array([0.0, 0.0, distance]) - R @ np.asarray(centre_mm, float)
    return matrix_to_rodrigues(R), t
