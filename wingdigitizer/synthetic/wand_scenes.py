"""Known-truth wand sequences for wand and self-calibration tests and benchmarks.

A wand of fixed length waved through a rig's volume: each frame a random
centre in a ball and a random direction, both ends projected into every
camera (NaN where an end falls outside an image or behind a camera), with
Gaussian pixel noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig

__all__ = ["WandScene", "troubled_wand_sequence", "wand_rig", "wand_scene"]


@dataclass(frozen=True)
class WandScene:
    """A synthetic wand sequence.

    Attributes
    ----------
    rig : CameraRig
        The true cameras.
    ends : ndarray of shape (n_frames, 2, 3), mm
        True wand ends.
    uv : ndarray of shape (n_cameras, n_frames, 2, 2), px, noisy, NaN where unseen
    uv_true : ndarray, same shape, noise-free
    background : ndarray of shape (n_bg, 3), mm
    bg_uv : ndarray of shape (n_cameras, n_bg, 2), px, noisy
    wand_length : float, mm
    noise_px : float
    """

    rig: CameraRig
    ends: np.ndarray
    uv: np.ndarray
    uv_true: np.ndarray
    background: np.ndarray
    bg_uv: np.ndarray
    wand_length: float
    noise_px: float


def wand_rig(
    n_cameras: int = 4,
    *,
    distance: float = 1500.0,
    c: float = 1400.0,
    size: tuple[int, int] = (1280, 1024),
    principal_point_offset: bool = False,
    distortion: float = 0.0,
) -> CameraRig:
    """A flight-arena rig: cameras on a ring around the origin, 25-40 degrees above it.

    Typical of a wand-calibrated rig (bird, bat or insect flight tunnel): about
    1.5 m from a ~0.6 m volume, c = 1400 px (a 1280 x 1024 sensor, ~50 degrees
    across). ``principal_point_offset`` moves the principal points a few pixels
    off centre; ``distortion`` is k1 (k2 = -k1 / 2).
    """
    cams = []
    for k in range(n_cameras):
        az = np.radians(360.0 * k / n_cameras + 15.0 * (k % 2))
        el = np.radians(25.0 + 15.0 * ((k * 7) % 3) / 2.0)
        centre = distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        off = np.array([3.0 * (k - 1), -2.0 * k]) if principal_point_offset else np.zeros(2)
        pp = np.array([(size[0] - 1) / 2, (size[1] - 1) / 2]) + off
        dist = np.array([distortion * (1 + 0.1 * k), -0.5 * distortion, 0.0, 0.0, 0.0])
        cams.append(
            Camera.look_at(
                f"cam{k + 1}",
                size,
                c * (1.0 + 0.03 * k),
                centre,
                np.array([0.0, 0.0, 0.0]) + 20.0 * k,
                principal_point=pp,
                distortion=dist,
            )
        )
    return CameraRig(cams)


def wand_scene(
    rig: CameraRig | None = None,
    *,
    n_frames: int = 300,
    wand_length: float = 200.0,
    radius: float = 300.0,
    n_background: int = 0,
    noise_px: float = 0.3,
    seed: int = 0,
) -> WandScene:
    """A wand waved through a ball of ``radius`` mm at the origin, seen by ``rig``."""
    rig = wand_rig() if rig is None else rig
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n_frames, 3))
    centre = (
        d
        / np.linalg.norm(d, axis=1, keepdims=True)
        * (radius * rng.random(n_frames) ** (1 / 3))[:, None]
    )
    u = rng.normal(size=(n_frames, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    ends = np.stack([centre - 0.5 * wand_length * u, centre + 0.5 * wand_length * u], 1)
    uv_true = rig.project(ends)  # (nc, nf, 2, 2)
    for k, cam in enumerate(rig.cameras):
        uv_true[k][~cam.in_image(uv_true[k])] = np.nan
    uv = uv_true + rng.normal(scale=noise_px, size=uv_true.shape)
    b = rng.normal(size=(n_background, 3))
    bg = b / np.linalg.norm(b, axis=1, keepdims=True) * radius * 1.2
    bg_uv = rig.project(bg) if n_background else np.zeros((rig.n_cameras, 0, 2))
    for k, cam in enumerate(rig.cameras):
        bg_uv[k][~cam.in_image(bg_uv[k])] = np.nan
    bg_uv = bg_uv + rng.normal(scale=noise_px, size=bg_uv.shape)
    return WandScene(rig, ends, uv, uv_true, bg, bg_uv, float(wand_length), float(noise_px))


def troubled_wand_sequence(
    rig: CameraRig | None = None,
    *,
    n_frames: int = 240,
    wand_length: float = 200.0,
    radius: float = 300.0,
    noise_px: float = 0.4,
    misclick_fraction: float = 0.02,
    misclick_px: tuple[float, float] = (8.0, 40.0),
    hidden_fraction: float = 0.08,
    lag_camera: int | None = 2,
    lag_frames: float = 0.5,
    seed: int = 0,
) -> WandScene:
    """A wand waved smoothly through the volume, digitized with the troubles of real data.

    The wand's centre follows a Lissajous path in a ball of ``radius`` mm and turns twice
    over the sequence, so that consecutive frames are near each other, as in a video (its
    ends move about 7 px per frame in the default rig at 240 frames). On top of ``noise_px`` per axis:

    - mis-clicks: ``misclick_fraction`` of the observations moved by ``misclick_px`` px
      (uniform in that range, random direction; kept inside the image): a click on the
      wrong end or on a blur;
    - an end hidden: ``hidden_fraction`` of each camera's (frame, end) observations missing
      (behind the wand, out of the image, not digitized);
    - unsynchronised: camera ``lag_camera`` (0-based, None for none) sees each frame
      ``lag_frames`` frames late (a trigger offset), so its points are where the wand was
      then.

    ``uv_true`` are the synchronised noise-free projections, ``ends`` the true ends.
    """
    rig = wand_rig() if rig is None else rig
    rng = np.random.default_rng(seed)
    ph = rng.uniform(0, 2 * np.pi, 6)

    def ends_at(t):
        t = np.asarray(t, float)
        w = 2 * np.pi / n_frames
        centre = (
            0.75
            * radius
            * np.stack(
                [np.sin(w * t + ph[0]), np.sin(1.3 * w * t + ph[1]), np.sin(1.7 * w * t + ph[2])],
                -1,
            )
        )
        th = 2 * w * t + ph[3]
        phi = 0.9 * np.sin(1.1 * w * t + ph[4])
        u = np.stack([np.cos(phi) * np.cos(th), np.cos(phi) * np.sin(th), np.sin(phi)], -1)
        return np.stack([centre - 0.5 * wand_length * u, centre + 0.5 * wand_length * u], -2)

    f = np.arange(n_frames, dtype=float)
    ends = ends_at(f)
    uv_true = rig.project(ends)  # (nc, nf, 2, 2)
    uv = uv_true.copy()
    if lag_camera is not None:
        uv[lag_camera] = rig.cameras[lag_camera].project(ends_at(f + lag_frames))
    uv = uv + rng.normal(scale=noise_px, size=uv.shape)
    for k, cam in enumerate(rig.cameras):
        uv[k][~cam.in_image(uv_true[k])] = np.nan
    m = rng.random(uv.shape[:3]) < misclick_fraction
    ang = rng.uniform(0, 2 * np.pi, int(m.sum()))
    mag = rng.uniform(*misclick_px, int(m.sum()))
    uv[m] += np.stack([np.cos(ang), np.sin(ang)], -1) * mag[:, None]
    uv[rng.random(uv.shape[:3]) < hidden_fraction] = np.nan
    for k, cam in enumerate(rig.cameras):  # a click is always inside the image
        w, h = cam.image_size
        uv[k, ..., 0] = np.clip(uv[k, ..., 0], -0.5, w - 0.5)
        uv[k, ..., 1] = np.clip(uv[k, ..., 1], -0.5, h - 0.5)
    return WandScene(
        rig,
        ends,
        uv,
        uv_true,
        np.zeros((0, 3)),
        np.zeros((rig.n_cameras, 0, 2)),
        wand_length,
        noise_px,
    )
