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

__all__ = ["WandScene", "wand_rig", "wand_scene"]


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


def wand_rig(n_cameras: int = 4, *, distance: float = 1500.0, c: float = 1400.0,
             size: tuple[int, int] = (1280, 1024), principal_point_offset: bool = False,
             distortion: float = 0.0) -> CameraRig:  # fmt: skip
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
        centre = distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                      np.sin(el)])  # fmt: skip
        off = np.array([3.0 * (k - 1), -2.0 * k]) if principal_point_offset else np.zeros(2)
        pp = np.array([(size[0] - 1) / 2, (size[1] - 1) / 2]) + off
        dist = np.array([distortion * (1 + 0.1 * k), -0.5 * distortion, 0.0, 0.0, 0.0])
        cams.append(Camera.look_at(f"cam{k + 1}", size, c * (1.0 + 0.03 * k), centre,
                                   np.array([0.0, 0.0, 0.0]) + 20.0 * k, principal_point=pp,
                                   distortion=dist))  # fmt: skip
    return CameraRig(cams)


def wand_scene(rig: CameraRig | None = None, *, n_frames: int = 300, wand_length: float = 200.0,
               radius: float = 300.0, n_background: int = 0, noise_px: float = 0.3,
               seed: int = 0) -> WandScene:  # fmt: skip
    """A wand waved through a ball of ``radius`` mm at the origin, seen by ``rig``."""
    rig = wand_rig() if rig is None else rig
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n_frames, 3))
    centre = d / np.linalg.norm(d, axis=1, keepdims=True) * (
        radius * rng.random(n_frames) ** (1 / 3))[:, None]  # fmt: skip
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
