"""Angle of incidence, spanwise twist, camber, and stroke timing.

Incidence (issue 23: the paper's definitions, Walker et al. 2009 sections 2.7 and 3.1) of a
unit chord vector ``d`` from trailing to leading edge, with ``z`` the unit vertical:

* chordlines parallel to the sagittal plane (the locust; "relative to the x-axis"): with
  ``n`` the sagittal plane's normal towards the insect's left, the horizontal forward axis
  within the plane ``f = unit(n x z)`` and the plane's "up" ``u = f x n``::

      incidence = atan2(d . u, d . f)

  the angle of the chord to the horizontal x axis within the sagittal plane (+ leading edge
  up; the same formula for both sides);
* chordlines perpendicular to the long axis ``e_s`` (the hoverfly; "relative to the
  horizontal"): with ``h = unit(z x e_s)`` (right wing; ``unit(e_s x z)`` left), the horizontal
  direction perpendicular to the long axis, on the leading-edge side at rest::

      incidence = atan2(d . z, d . h)

  the angle of the chord to the horizontal, measured in the vertical plane ``(h, z)`` (the
  plane of the wing's sweeping motion, perpendicular to the horizontal projection of the long
  axis), from the anatomical undersurface: an inverted wing (leading edge on the other side,
  ``d . h < 0``) reads beyond 90 deg.

`INCIDENCE_DEFINITIONS`: ``"paper"`` (the above; the default) and ``"long-axis-rotation"``
(before issue 23, for every chordline choice: the rotation of the chord about the long axis,
``atan2(d . v, d . h)`` with ``v = e_s x h`` (right) or ``h x e_s`` (left)). All in (-180,
180], 0 for a flat wing at rest.

Twist is the incidence minus that of the most proximal station (wrapped to (-180, 180]);
camber the signed largest deviation of the section from its chordline over the chord, in
percent, positive towards the dorsal side (`WingSurface.camber`).

Stroke timing (`stroke_timing`): without a body frame, the wing tip's stroke coordinate is the
long axis ``e_s`` projected on the main direction of its motion (first principal component,
signed so that it points up); its minima are the starts of the upstrokes. With a body frame
(`wingdigitizer.analysis.body`), the upstroke starts at the anterior reversal of the wing tip
in the body frame: the maxima of ``(tip - root) . x_b`` (independent of the world's vertical).
Reversals are refined to sub-frame precision by a parabola through the neighbouring frames;
``t_hat`` runs linearly from 0 at one upstroke start to 1 at the next. Before the first and
after the last upstroke start it is extrapolated with the neighbouring beat's length, and
flagged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import find_peaks

from wingdigitizer.analysis.surface import WingSurface

__all__ = [
    "CAMBER_MAX_GAIN",
    "INCIDENCE_DEFINITIONS",
    "wrap_deg",
    "horizontal_axes",
    "incidence_deg",
    "station_angles",
    "surface_incidence",
    "StrokeTiming",
    "stroke_timing",
]


def _cross(a, b) -> np.ndarray:
    """``np.cross`` of (..., 3) arrays (broadcast), without its axis bookkeeping (a hot spot of
    the Monte Carlo draws)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def wrap_deg(a) -> np.ndarray:
    """Angles wrapped to (-180, 180] degrees."""
    a = np.asarray(a, float)
    w = np.mod(a + 180.0, 360.0) - 180.0
    return np.where(w == -180.0, 180.0, w)


def horizontal_axes(
    e_s: np.ndarray, vertical: np.ndarray, side: str
) -> tuple[np.ndarray, np.ndarray]:
    """``(h, v)`` for unit long axes ``e_s`` (..., 3) (NaN where ``e_s`` is vertical)."""
    z = np.broadcast_to(np.asarray(vertical, float), np.shape(e_s))
    h = _cross(z, e_s) if side == "right" else _cross(e_s, z)
    nh = np.linalg.norm(h, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        h = np.where(nh > 1e-9, h / nh, np.nan)
    v = _cross(e_s, h) if side == "right" else _cross(h, e_s)
    return h, v


#: Incidence definitions: the paper's (per chordline choice; the default) and the rotation
#: about the long axis used before issue 23.
INCIDENCE_DEFINITIONS = ("paper", "long-axis-rotation")


def _unit(a: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 1e-9, a / n, np.nan)


def incidence_deg(
    d: np.ndarray,
    e_s: np.ndarray,
    vertical: np.ndarray,
    side: str,
    *,
    chordlines: str = "perpendicular-to-long-axis",
    sagittal_normal=None,
    definition: str = "paper",
) -> np.ndarray:
    """Morphological angle of incidence (deg, (-180, 180]) of unit chord vectors ``d``
    (..., 3), trailing to leading edge, for long axes ``e_s`` (broadcast); see the module
    docstring. ``sagittal_normal`` (..., 3) is needed with sagittal chordlines and the
    ``"paper"`` definition (its sign does not matter: it is turned towards the insect's left,
    away from a right wing's long axis, towards a left wing's)."""
    d = np.asarray(d, float)
    e_s = np.broadcast_to(np.asarray(e_s, float), d.shape)
    if definition == "long-axis-rotation":
        h, v = horizontal_axes(e_s, vertical, side)
        return wrap_deg(np.degrees(np.arctan2(np.sum(d * v, -1), np.sum(d * h, -1))))
    if definition != "paper":
        raise ValueError(f"unknown incidence definition {definition!r}")
    z = np.broadcast_to(np.asarray(vertical, float), d.shape)
    if chordlines == "parallel-to-sagittal-plane":
        n = np.broadcast_to(np.asarray(sagittal_normal, float), d.shape)
        # towards the insect's left: away from a right wing, towards a left one
        towards_wing = np.sum(n * e_s, -1, keepdims=True)
        sign = (
            np.where(towards_wing > 0, -1.0, 1.0)
            if side == "right"
            else np.where(towards_wing < 0, -1.0, 1.0)
        )
        n = _unit(n * sign)
        f = _unit(_cross(n, z))
        u = _cross(f, n)
        a = np.arctan2(np.sum(d * u, -1), np.sum(d * f, -1))
    else:
        h, _ = horizontal_axes(e_s, vertical, side)
        a = np.arctan2(np.sum(d * z, -1), np.sum(d * h, -1))
    return wrap_deg(np.degrees(a))


#: Camber is reported (not NaN) only where its noise gain (`WingSurface.camber_and_gain`: mm
#: of camber SD per mm of point error) is at most this: beyond, the interior points do not
#: reach the section and the camber field is extrapolated (docs/analysis.md).
CAMBER_MAX_GAIN = 10.0


def surface_incidence(surf: WingSurface, d: np.ndarray, vertical, definition: str = "paper"):
    """`incidence_deg` of chord vectors ``d`` (k, 3) of one frame's surface (its chordline
    choice and sagittal normal)."""
    return incidence_deg(
        d,
        surf.e_s,
        vertical,
        surf.side,
        chordlines=surf.chordlines,
        sagittal_normal=surf.plane_normal,
        definition=definition,
    )


def camber_runner_up(e: np.ndarray) -> np.ndarray:
    """The chordwise sample of each camber profile's second extreme (-1 where it has none).

    ``e`` (..., X): camber line heights along the chord. Of the local maxima of ``|e|``
    (interior samples at least as high as both neighbours), the highest other than the
    profile's global extreme: the camber a section would read if noise lifted that lobe
    above the first (issue 23, the Monte Carlo's `selection` term)."""
    a = np.abs(np.asarray(e, float))
    j = np.argmax(a, axis=-1)
    peak = np.zeros(a.shape, bool)
    peak[..., 1:-1] = (a[..., 1:-1] >= a[..., :-2]) & (a[..., 1:-1] >= a[..., 2:])
    peak &= np.isfinite(a)
    np.put_along_axis(peak, j[..., None], False, -1)
    # a plateau's neighbouring samples are one lobe, not two
    jm, jp = np.clip(j - 1, 0, a.shape[-1] - 1), np.clip(j + 1, 0, a.shape[-1] - 1)
    np.put_along_axis(peak, jm[..., None], False, -1)
    np.put_along_axis(peak, jp[..., None], False, -1)
    masked = np.where(peak, a, -np.inf)
    j2 = np.argmax(masked, axis=-1)
    return np.where(peak.any(-1), j2, -1)


def station_angles(
    surf: WingSurface,
    stations,
    vertical,
    definition: str = "paper",
    camber_at=None,
    camber_alt_at=None,
) -> dict[str, np.ndarray]:
    """Incidence (deg, by ``definition``, `INCIDENCE_DEFINITIONS`), twist (deg, relative to
    the first station), camber (%) and chord (mm) at ``stations`` (k,) of one frame's surface,
    and ``camber_gain`` (k,), the camber's noise gain; camber is NaN where that gain exceeds
    `CAMBER_MAX_GAIN` (not determined). ``camber_xi_index`` (k,) int: the chordwise sample
    (of 201, leading to trailing edge) of each section's signed extreme, where the camber is
    read unless ``camber_at`` (k,) int gives another sample (-1: the extreme; the Monte Carlo
    reads every draw at the data's extreme, `wingdigitizer.analysis.batch.BatchAngles`).
    ``camber_alt`` (k,), %: the profile at its second extreme (`camber_runner_up`, index
    ``camber_alt_xi_index``) or at ``camber_alt_at`` (k,) where given; NaN where none."""
    st = np.atleast_1d(np.asarray(stations, float))
    sec = surf.sections(st)
    inc = surface_incidence(surf, sec["d"], vertical, definition)
    twist = wrap_deg(inc - inc[0])
    cam, gain = surf.camber_and_gain(st)
    xi = np.linspace(0.0, 1.0, 201)
    e = surf.eta(st[:, None], xi[None, :])  # as camber_and_gain samples the chord
    j = np.argmax(np.abs(e), axis=1)
    if camber_at is not None:
        jr = np.asarray(camber_at, int)
        pick = np.take_along_axis(e, np.clip(jr, 0, len(xi) - 1)[:, None], 1)[:, 0]
        cam = np.where(jr >= 0, pick, cam)
    camber = 100.0 * cam
    camber[~np.isfinite(inc) | (gain > CAMBER_MAX_GAIN)] = np.nan
    gain[~np.isfinite(inc)] = np.nan
    j2 = camber_runner_up(e)
    j2r = j2 if camber_alt_at is None else np.asarray(camber_alt_at, int)
    alt = 100.0 * np.take_along_axis(e, np.clip(j2r, 0, len(xi) - 1)[:, None], 1)[:, 0]
    alt = np.where((j2r >= 0) & np.isfinite(camber), alt, np.nan)
    return {
        "camber_alt": alt,
        "camber_alt_xi_index": j2,
        "incidence": inc,
        "twist": twist,
        "camber": camber,
        "chord": sec["chord"],
        "camber_gain": gain,
        "camber_xi_index": j,
    }


@dataclass(frozen=True)
class StrokeTiming:
    """Stroke reversals and ``t_hat`` of one wing over ``F`` frames.

    Attributes
    ----------
    stroke : ndarray (F,)
        Stroke coordinate (the long axis along its main direction of motion, up +; with a body
        frame ``(tip - root) . x_b``, forward +); NaN where the wing was not measured.
    upstroke_starts, downstroke_starts : ndarray of int
        Frames of the stroke reversals (bottom, top; with a body frame anterior, posterior).
    t_hat : ndarray (F,)
        Proportion of the way through the wingbeat from the start of the upstroke, [0, 1).
    t_hat_extrapolated : ndarray (F,) of bool
        Frames before the first or after the last upstroke start.
    period_frames : float
        Median beat length, frames (NaN with fewer than two upstroke starts).
    """

    stroke: np.ndarray
    upstroke_starts: np.ndarray
    downstroke_starts: np.ndarray
    t_hat: np.ndarray
    t_hat_extrapolated: np.ndarray
    period_frames: float


def _dominant_period(y: np.ndarray) -> float:
    y = y - y.mean()
    n = len(y)
    spec = np.abs(np.fft.rfft(y * np.hanning(n), 4 * n)) ** 2
    f = np.fft.rfftfreq(4 * n)
    spec[f < 1.5 / n] = 0  # below 1.5 cycles per record: no beat to time
    k = int(np.argmax(spec))
    return 1.0 / f[k] if f[k] > 0 else float("nan")


def stroke_timing(e_s: np.ndarray, vertical, *, forward=None) -> StrokeTiming:
    """Stroke reversals and ``t_hat`` from the long axis ``e_s`` (F, 3) (NaN rows allowed).

    With ``forward`` (F, 3), the body's forward axis ``x_b`` per frame, ``e_s`` may be the
    unnormalised root-to-tip vector: the stroke coordinate is then ``e_s . x_b`` (forward +)
    and the upstrokes start at its maxima, the anterior reversals (the world's vertical is
    not used); the downstrokes at its minima."""
    e_s = np.asarray(e_s, float)
    F = len(e_s)
    if forward is not None:
        fwd = np.asarray(forward, float)
        ok = np.isfinite(e_s).all(1) & np.isfinite(fwd).all(1)
        coord = np.where(ok, np.sum(np.nan_to_num(e_s) * np.nan_to_num(fwd), 1), np.nan)
        return _timing_from(-coord, ok, stroke=coord)
    ok = np.isfinite(e_s).all(1)
    stroke = np.full(F, np.nan)
    empty = np.array([], int)
    nan_t = np.full(F, np.nan)
    if ok.sum() < 8:
        return StrokeTiming(stroke, empty, empty, nan_t, np.zeros(F, bool), float("nan"))
    E = e_s[ok] - e_s[ok].mean(0)
    _, _, vt = np.linalg.svd(E, full_matrices=False)
    p = vt[0]
    if p @ np.asarray(vertical, float) < 0:
        p = -p
    stroke[ok] = e_s[ok] @ p
    return _timing_from(stroke, ok, stroke=stroke)


def _timing_from(sig: np.ndarray, ok: np.ndarray, *, stroke: np.ndarray) -> StrokeTiming:
    """Timing from a signal whose minima are the upstroke starts (``stroke`` is reported)."""
    F = len(sig)
    empty = np.array([], int)
    nan_t = np.full(F, np.nan)
    if ok.sum() < 8:
        return StrokeTiming(stroke, empty, empty, nan_t, np.zeros(F, bool), float("nan"))
    # Fill small holes for peak finding only.
    idx = np.arange(F)
    y = np.interp(idx, idx[ok], sig[ok])
    period = _dominant_period(y[ok.argmax() : F - ok[::-1].argmax()])
    if not np.isfinite(period) or period < 4:
        return StrokeTiming(stroke, empty, empty, nan_t, np.zeros(F, bool), float("nan"))
    prom = 0.25 * (np.nanmax(sig[ok]) - np.nanmin(sig[ok]))
    dist = max(1, int(0.6 * period))
    mins, _ = find_peaks(-y, distance=dist, prominence=prom)
    maxs, _ = find_peaks(y, distance=dist, prominence=prom)
    mins = mins[ok[mins]]
    maxs = maxs[ok[maxs]]

    # Refine each reversal to a fractional frame with a parabola through its neighbours.
    def refine(i):
        out = []
        for k in i:
            if 0 < k < F - 1:
                a, b, c = y[k - 1], y[k], y[k + 1]
                den = a - 2 * b + c
                out.append(k + (0.5 * (a - c) / den if den != 0 else 0.0))
            else:
                out.append(float(k))
        return np.array(out)

    t_min = refine(mins)
    t_hat = np.full(F, np.nan)
    extrap = np.zeros(F, bool)
    if len(t_min) >= 2:
        per = float(np.median(np.diff(t_min)))
        knots = np.concatenate(
            [[t_min[0] - np.diff(t_min)[0]], t_min, [t_min[-1] + np.diff(t_min)[-1]]]
        )
        j = np.clip(np.searchsorted(knots, idx, side="right") - 1, 0, len(knots) - 2)
        t_hat = (idx - knots[j]) / (knots[j + 1] - knots[j])
        t_hat = np.clip(t_hat, 0.0, np.nextafter(1.0, 0.0))
        extrap = (idx < t_min[0]) | (idx >= t_min[-1])
        # Frames beyond one extrapolated beat are not timed.
        far = (idx < knots[0]) | (idx >= knots[-1])
        t_hat[far] = np.nan
    elif len(t_min) == 1:
        per = period
        t_hat = np.mod((idx - t_min[0]) / per, 1.0)
        extrap[:] = True
    else:
        per = period
    t_hat[~ok] = np.nan
    return StrokeTiming(stroke, mins.astype(int), maxs.astype(int), t_hat, extrap, float(per))
