"""Body kinematics: the body frame from three body points, its pitch, yaw and bank, and the
wing's stroke, deviation and pitch angles in that frame.

The paper's three body points (Walker et al. 2009, figure 5: "fixing it with respect to the
tracked points on the head and the body"), named in the wing definition's ``body`` mapping
``{"antennae_base": A, "labrum_tip": B, "abdomen_tip": C}`` (filtered like the wing's points):

* forward ``x_b = unit(mid(A, B) - C)``;
* dorsal ``z_b = unit((A - B) - ((A - B) . x_b) x_b)`` (the antennae base lies dorsal of the
  labrum tip);
* left ``y_b = z_b x x_b``.

With ``v`` the unit vertical and ``e1, e2`` the world's horizontal axes (``e1`` world x made
horizontal, or world y if x is vertical; ``e2 = v x e1``)::

    pitch = asin(x_b . v)                    nose up +
    yaw   = atan2(x_b . e2, x_b . e1)         heading, + anticlockwise seen from above
    bank  = atan2(y_b . v, z_b . v)           + left side up (right wing down)

Wing angles in the body frame (`wing_body_angles`), with ``e`` the unit root-to-tip vector,
``lat = -y_b`` for a right wing (``+y_b`` left) and ``d`` the unit chord (trailing to leading
edge) of the station nearest mid-span:

    stroke    = atan2(e . x_b, e . lat)       + forward of the body's transverse axis
    deviation = asin(e . z_b)                 + dorsal of the body's x-y plane
    pitch     = atan2(d . w, d . h)           h = unit(z_b x e) (right) / unit(e x z_b)
                                              (left), w = e x h (right) / h x e (left):
                                              the chord's rotation about the long axis from
                                              the body's horizontal, + leading edge dorsal

This module works on arrays; it knows nothing about projects or files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "BodyKinematics",
    "body_frame",
    "body_kinematics",
    "horizontal_basis",
    "wing_body_angles",
]


def _unit(a: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 1e-12, a / n, np.nan)


def horizontal_basis(vertical) -> tuple[np.ndarray, np.ndarray]:
    """``(e1, e2)``: world x made horizontal (world y if x is vertical), and ``v x e1``."""
    v = np.asarray(vertical, float)
    v = v / np.linalg.norm(v)
    x = np.array([1.0, 0.0, 0.0])
    if abs(x @ v) > 0.99:
        x = np.array([0.0, 1.0, 0.0])
    e1 = x - (x @ v) * v
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(v, e1)


def body_frame(antennae_base, labrum_tip, abdomen_tip) -> np.ndarray:
    """Body axes (F, 3, 3): rows ``x_b`` (forward), ``y_b`` (left), ``z_b`` (dorsal) per
    frame of the three points (F, 3) mm; NaN where a point is missing or degenerate."""
    A, B, C = (np.asarray(p, float) for p in (antennae_base, labrum_tip, abdomen_tip))
    x = _unit(0.5 * (A + B) - C)
    ab = A - B
    z = _unit(ab - np.sum(ab * x, -1, keepdims=True) * x)
    y = np.cross(z, x)
    return np.stack([x, y, z], -2)


@dataclass(frozen=True)
class BodyKinematics:
    """Body angles per frame (F,), degrees, and the body axes (F, 3, 3) (rows x_b, y_b, z_b)."""

    pitch_deg: np.ndarray
    yaw_deg: np.ndarray
    bank_deg: np.ndarray
    axes: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.axes).all((1, 2))


def body_kinematics(antennae_base, labrum_tip, abdomen_tip, vertical) -> BodyKinematics:
    """Pitch, yaw and bank (see the module docstring) of the body frame of three points."""
    R = body_frame(antennae_base, labrum_tip, abdomen_tip)
    v = np.asarray(vertical, float)
    v = v / np.linalg.norm(v)
    e1, e2 = horizontal_basis(v)
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    pitch = np.degrees(np.arcsin(np.clip(x @ v, -1.0, 1.0)))
    yaw = np.degrees(np.arctan2(x @ e2, x @ e1))
    bank = np.degrees(np.arctan2(y @ v, z @ v))
    return BodyKinematics(pitch_deg=pitch, yaw_deg=yaw, bank_deg=bank, axes=R)


def wing_body_angles(axes: np.ndarray, root, tip, chord_d, side: str) -> dict[str, np.ndarray]:
    """Stroke, deviation and pitch (F,) deg of a wing in the body frame (module docstring).

    ``axes`` (F, 3, 3) from `body_frame`; ``root``, ``tip`` (F, 3) mm; ``chord_d`` (F, 3) unit
    chord vectors (trailing to leading edge) at mid-span; ``side`` "left" or "right"."""
    x, y, z = axes[:, 0], axes[:, 1], axes[:, 2]
    e = _unit(np.asarray(tip, float) - np.asarray(root, float))
    lat = -y if side == "right" else y
    stroke = np.degrees(np.arctan2(np.sum(e * x, -1), np.sum(e * lat, -1)))
    dev = np.degrees(np.arcsin(np.clip(np.sum(e * z, -1), -1.0, 1.0)))
    h = _unit(np.cross(z, e) if side == "right" else np.cross(e, z))
    w = np.cross(e, h) if side == "right" else np.cross(h, e)
    d = np.asarray(chord_d, float)
    pitch = np.degrees(np.arctan2(np.sum(d * w, -1), np.sum(d * h, -1)))
    return {"stroke_deg": stroke, "deviation_deg": dev, "pitch_deg": pitch}
