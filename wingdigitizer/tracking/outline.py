"""Outline (edge) points matched between cameras along epipolar curves (paper section 2.6).

A point clicked on the wing's outline in one camera has no texture to match,
but its ray meets the outline once: in every other camera the match lies
where the epipolar curve of the click crosses the outline. `OutlineMatcher`
finds it:

1. the click is snapped to the edge under it in its own view
   (`~wingdigitizer.tracking.edges.find_edge_near`); a click with no edge
   within `OutlineMatcher.snap_radius_px` is refused, with the reason;
2. in each other camera the image is sampled along the epipolar curve
   (`CameraRig.epipolar_curve`, curved where the lens distorts) and every edge
   it crosses becomes a candidate, refined to sub-pixel across the edge
   (`~wingdigitizer.tracking.edges.curves_candidates`);
3. each candidate fixes a depth along the click's ray: triangulated with the
   click and projected into the remaining cameras, the right one lands on an
   edge there too. The hypothesis that most other cameras support (then the
   strongest edges) wins, and each camera takes its candidate nearest the
   winner's projection; a shallow crossing's or a corner's support counts
   less (`_WEAK_SUPPORT`). The 3D point must land on the wing (or the body) in the
   silhouettes of the cameras it does not come from (`OutlineMatcher._off_the_wing`),
   else the views it comes from are flagged;
4. every match reports the angle at which the curve crosses the edge. Below
   `OutlineMatcher.min_crossing_deg` (15 deg) the position along the curve is
   ill-determined (its error grows as ``1 / sin angle``): the match is flagged,
   left out of the 3D point, and the flag names the camera pair the 3D point
   comes from instead. So is a match where the edge's direction is ill-defined
   (a corner, a junction), a step where a line was clicked, and a view that
   the other three place elsewhere (`OutlineMatcher._odd_one_out`);
5. the 3D point comes from the click and the trusted matches, each of those an
   edge constraint (`OutlineMatcher._triangulate`), with its own covariance.

`sample_polyline` spaces N points evenly along a drawn outline;
`OutlineMatcher.propose` carries outline points to a new frame from their 3D
positions on the previous one.

What this module does not do: store anything (see
`wingdigitizer.tracking.outline_session`), or draw (see
`wingdigitizer.gui.outline_mode`).

Examples
--------
>>> from wingdigitizer.synthetic import locust_rig
>>> m = OutlineMatcher(locust_rig())
>>> m.min_crossing_deg
15.0
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from wingdigitizer.errors import InputError
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.tracking.edges import (
    EdgeCandidate,
    as_float_image,
    curves_candidates,
    estimate_image_noise,
    find_edge_near,
    fit_candidates,
    full_scale,
)
from wingdigitizer.tracking.outline_silhouette import (
    Silhouette,
    boundaries_candidates,
    fit_front_lit_candidates,
    snap_to_boundary,
    wing_width,
)

__all__ = [
    "DEFAULT_MIN_COHERENCE",
    "DEFAULT_MIN_CROSSING_DEG",
    "UNCHECKED_FLAG",
    "EdgeImages",
    "OutlineMatch",
    "OutlineMatcher",
    "ViewMatch",
    "sample_polyline",
]

#: Matches whose epipolar curve crosses the edge at a shallower angle are flagged.
DEFAULT_MIN_CROSSING_DEG = 15.0
#: Matches where one direction describes the edge this poorly (structure-tensor coherence,
#: 0..1) are flagged: a corner (the wing's tip or root) or a junction (a vein, a marker, the
#: body meeting the outline), where the crossing angle and the edge's position are
#: ill-defined. Measured on the demo: 2% of correct matches fall below 0.8, a third of the
#: wrong ones.
DEFAULT_MIN_COHERENCE = 0.8
#: Matches whose edge the blurred-margin fit places less certainly than this across it
#: (`EdgeCandidate.edge_sigma_px`, px: a motion-blurred margin, a sliver of a wing seen
#: nearly edge-on) are flagged and left out of the 3D point: the issue's 0.5 px budget.
MAX_EDGE_SIGMA_PX = 0.5
#: The clicked view's flag where there is no background model to check the click against.
UNCHECKED_FLAG = (
    "not checked against the wing's silhouette (no background model): the "
    "click may have snapped to a vein inside the wing"
)
#: Smallest edge contrast, as a fraction of the image's full scale per px (uint8: ~5 grey/px).
DEFAULT_MIN_GRADIENT = 0.02
#: Error model of the cross-camera check: localisation error across an edge, a floor for
#: everything else (calibration, edge model), px; and the gate, in standard deviations.
_SIGMA_ACROSS_PX = 0.4
_SIGMA_MODEL_PX = 0.6
#: How far from another camera's silhouette a lone camera's candidate may project, px
#: (`OutlineMatcher._lone_camera`).
_LONE_REACH_PX = 3.0
_GATE = 3.0
#: How far from a camera's silhouette the 3D point may project in `OutlineMatcher._off_the_wing`
#: (px) where that camera's epipolar curve crosses no boundary at all: front-lit, the
#: silhouette can lack the wing's margin by up to ~4 px (the 8-point ring 3 px out this
#: replaces reached 4.2 px on its diagonals; on le_veins seed 2 a right point projected 4 px
#: off cam3's silhouette, which its curve never entered, every view within 0.2 px). Where
#: the curve crosses the boundary elsewhere, `_LONE_REACH_PX`: a wrong depth at the wing's
#: root falls 4-8 px onto the background there (le_veins seeds 8 and 2).
_OFF_WING_REACH_PX = 4.5
#: The points of that disc, 0.5 px apart in radius, 16 directions: a ring only at its rim
#: steps over a front-lit marginal vein's thin silhouette 0.5-2 px beside a right point
#: (le_veins seed 2: 3 right three-view points, all views within 0.1 px, were flagged so).
_REACH_DISC = np.concatenate(
    [
        np.zeros((1, 2)),
        *(
            rad * np.stack([np.cos(a), np.sin(a)], 1)
            for rad in np.arange(0.5, _OFF_WING_REACH_PX + 1e-9, 0.5)
            for a in [np.linspace(0.0, 2 * np.pi, 16, endpoint=False)]
        ),
    ]
)
#: The support a shallow crossing's or a corner's candidate lends a hypothesis in
#: `OutlineMatcher._choose` (a steep, well-defined edge's: 1).
_WEAK_SUPPORT = 0.75
#: ... and a corner's (an ill-defined edge direction: structure-tensor coherence below
#: ``min_coherence``): half a steep edge's. The gate takes a corner's position along the
#: curve as certain as a steep edge's, while its crossing angle and position across the edge
#: are both ill-defined (the wing's root, where its margins meet the body). At 0.75 two
#: corners and a steep step 9-25 px off outvoted the right depth (a steep step and the
#: marginal vein's centre) near le_veins seed 8's root, 4 views unflagged and wrong; on seeds
#: 0-8 of all five sequences (every 20th frame) 0.5 changes 12 choices, none for the worse
#: (0.4: 16, 3 for the worse; 0.6: 7).
_CORNER_SUPPORT = 0.5
#: The support lent by a camera whose silhouette boundary passes through a hypothesis's
#: projection (within `_ON_BOUNDARY_DISC`) where none of its candidates does
#: (`OutlineMatcher._choose`, a clicked step only): its curve runs along the boundary there, a
#: crossing too shallow to be found, and the margin the click lies on is the silhouette's
#: boundary in every view. Less than a shallow candidate's (the boundary runs along the
#: curve: it agrees with a stretch of depths, not one), and never the only support. At the
#: wing's root, where its two margins meet, the click's true crossings in one or two other
#: views run along their curves (0-10 deg) while two views agree steeply on the other margin
#: (20-39 px off); there the other margin's depth falls inside the body or the membrane in
#: the view that crosses the click's margin steeply (issue 22, sixth round).
_BOUNDARY_SUPPORT = 0.5
#: A boundary there is a clear one: the silhouette's level (|log difference| / threshold)
#: below the first and above the second within `_ON_BOUNDARY_DISC`. Front-lit near the
#: root the membrane can hover about the threshold (0.1-1.0 over 6 px on forewing_patches
#: seed 3): no evidence of a boundary.
_ON_BOUNDARY_LEVELS = (0.5, 2.0)
#: Centre and three rings (1, 2, 3 px, 8 directions) where that boundary is looked for.
_ON_BOUNDARY_DISC = np.concatenate(
    [
        np.zeros((1, 2)),
        *(
            rad * np.stack([np.cos(a), np.sin(a)], 1)
            for rad in (1.0, 2.0, 3.0)
            for a in [np.linspace(0.0, 2 * np.pi, 8, endpoint=False)]
        ),
    ]
)
#: A corner view (edge direction ill-defined) is trusted where it lies within this of the
#: projection of the 3D point from the click and two or more other trusted views, px
#: (`OutlineMatcher._confirmed_corners`; the goal's tolerance).
_CORNER_AGREE_PX = 0.5
#: Where the clicked view's wing is narrower than this across the click (px, to the
#: silhouette's other margin: `outline_silhouette.wing_width`), that camera sees the wing
#: edge-on there: the click's ray runs along the wing, whose outline it meets at a shallow
#: angle in the other views and again elsewhere, and the two margins of the sliver lie
#: within one edge fit's window (10 px front-lit; a dark line pairs up to 7 px). The other
#: views are flagged (`OutlineMatcher._edge_on_click`). On hoverfly_junctions seeds 5 and 6
#: (every 10th frame) all 24 unflagged views of such clicks were wrong (6-320 px); of
#: those 8-12 px wide, 2 of 2 right (issue 22, fourth round).
EDGE_ON_PX = 8.0
#: ... and beyond the sliver the frame differs from outside the click by less than this
#: fraction of the sliver's own contrast (in log intensity).
_EDGE_ON_BEYOND = 0.3
#: Samples of each epipolar curve (`CameraRig.epipolar_curve`): ~10 px apart on a 1024 px
#: view, where a curve bent by 6 px end to end departs from its chords by < 0.001 px.
_CURVE_SAMPLES = 100
#: A view farther than this many standard deviations from where the other views place it
#: is flagged (`OutlineMatcher._odd_one_out`).
_ODD_SD = 2.0
#: The continuation of a stroke (`OutlineMatcher.match_many`): the clicks of one frame lie on
#: one smooth outline, so each click's 3D point continues its neighbours' (a polynomial in
#: the clicks' arc length in the clicked view through the nearest two on each side, or
#: through the last three on one side at an end). Where the chosen depth along the click's
#: ray lies farther from that prediction than this fraction of the clicks' spacing, the
#: hypotheses within it gain `_CONTINUE_SUPPORT` (`OutlineMatcher._continuation_vote`).
#: Front-lit at the wing's root two views agree on its other margin (cam3's and cam4's edge
#: planes coinciding at the wrong depth) while the right depth has one steep view and a
#: shallow one: on le_veins seeds 12 and 16 and forewing_patches seed 9 (every 20th frame)
#: the three previous clicks' quadratic misses the right depth by 0.16-0.28 of the spacing
#: and the wrong one by 0.61-0.71. Closer depths are beyond what the continuation can tell:
#: in the interior, near the tip, it missed by 0.08 of the spacing, where two candidates
#: 1 mm apart on the ray were a vein and the margin (issue 22, seventh round).
_CONTINUE_REACH = 0.5
_CONTINUE_SUPPORT = 1.0
#: ... and only where the continuation passes within this fraction of the spacing of the
#: click's own ray (`OutlineMatcher._continuation`): where it misses the ray farther the
#: outline bends between the clicks (the fly's root, 2.4 mm between clicks) and its miss
#: along the ray, the depth, is as large: on the corpus (seeds 0-17 of the five sequences,
#: every 20th frame) the right depth lay within 0.31 spacings of it for 99% of the 3791
#: clicks where it passed within 0.2 (5 beyond 0.5, all hoverfly_junctions seed 14 frame
#: 40), up to 4.5 elsewhere (fly_bare_edge's root, 2.4 mm between clicks).
_CONTINUE_ACROSS = 0.2
#: Click rays `OutlineMatcher._click_ray` keeps (a proposal's points, a drawn outline's).
_RAY_MEMO = 64


class EdgeImages:
    """One synchronized frame's images, checked against the rig and ready for edge finding.

    Parameters
    ----------
    rig : CameraRig
    images : sequence of 2D arrays (or None where a camera has no image), one per camera
    frame : int, optional
        Named in messages.
    backgrounds : sequence of 2D arrays (or None), one per camera, optional
        Each camera's background model (`outline_silhouette.background_model`: the median
        of frames spread over the sequence). Where there is one, outline points lie only on
        the wing's silhouette boundary against it (`Silhouette`); where there is none, on
        any edge, and the clicked view is flagged as unchecked.

    Raises
    ------
    InputError
        If the number of images is not the number of cameras, or an image's (or a
        background's) size differs from its camera's calibrated size.
    """

    def __init__(
        self,
        rig: CameraRig,
        images: Sequence[np.ndarray | None],
        *,
        frame: int | None = None,
        backgrounds: Sequence[np.ndarray | None] | None = None,
    ) -> None:
        if len(images) != rig.n_cameras:
            raise InputError(f"{len(images)} images for {rig.n_cameras} cameras")
        where = "" if frame is None else f" at frame {frame}"
        self.rig = rig
        self._raw = list(images)
        for cam, im in zip(rig.cameras, images, strict=True):
            if im is None:
                continue
            h, w = np.shape(im)[:2]
            if (w, h) != tuple(cam.image_size):
                raise InputError(
                    f"camera {cam.name!r}{where}: the frame is {w} x {h} px but the "
                    f"calibration is for {cam.image_size[0]} x {cam.image_size[1]} px; "
                    "outline matching needs frames of the calibrated size"
                )
        bgs = list(backgrounds) if backgrounds is not None else [None] * rig.n_cameras
        if len(bgs) != rig.n_cameras:
            raise InputError(f"{len(bgs)} background models for {rig.n_cameras} cameras")
        for cam, bg in zip(rig.cameras, bgs, strict=True):
            if bg is not None and tuple(np.shape(bg)[:2][::-1]) != tuple(cam.image_size):
                h, w = np.shape(bg)[:2]
                raise InputError(
                    f"camera {cam.name!r}: the background model is {w} x {h} px "
                    f"but the calibration is for {cam.image_size[0]} x "
                    f"{cam.image_size[1]} px"
                )
        self._bg = bgs
        self._float: dict[int, np.ndarray] = {}
        self._noise: dict[int, float] = {}
        self._scale: dict[int, float] = {}
        self._sil: dict[int, Silhouette | None] = {}

    def available(self, k: int) -> bool:
        return self._raw[k] is not None

    def image(self, k: int) -> np.ndarray:
        if k not in self._float:
            raw = self._raw[k]
            if raw is None:
                raise InputError(f"no image in camera {k + 1}")
            self._float[k] = as_float_image(raw)
        return self._float[k]

    def noise(self, k: int) -> float:
        if k not in self._noise:
            self._noise[k] = estimate_image_noise(self.image(k))
        return self._noise[k]

    def silhouette(self, k: int) -> Silhouette | None:
        """Camera k's `Silhouette` (None without an image or a background model)."""
        if k not in self._sil:
            bg = self._bg[k]
            self._sil[k] = (
                Silhouette(self.image(k), bg)
                if self._raw[k] is not None and bg is not None
                else None
            )
        return self._sil[k]

    def scale(self, k: int) -> float:
        """Full scale of camera k's intensities (its dtype's; a float image's maximum)."""
        if k not in self._scale:
            raw = self._raw[k]
            if raw is None:
                raise InputError(f"no image in camera {k + 1}")
            fs = full_scale(raw)
            if np.asarray(raw).dtype.kind == "f":
                fs = float(np.nanmax(self.image(k))) or 1.0
            self._scale[k] = fs
        return self._scale[k]


@dataclass(frozen=True)
class ViewMatch:
    """The match of an outline point in one camera.

    Attributes
    ----------
    camera : int
    xy : ndarray (2,), px; NaN if there is none
    crossing_deg : float; angle between the epipolar curve and the edge, deg (NaN if none,
        for the clicked camera and for a position placed by hand)
    flag : str; "" if trusted, else why not
    candidates : tuple of EdgeCandidate; every edge on the curve, in the order Tab cycles
        (the chosen one first)
    chosen : int; index into candidates (-1: none, or a hand-placed position)
    curve : ndarray (k, 2); the epipolar curve, px (empty for the clicked camera)
    sigma_px : float; localisation error along the curve, px
    """

    camera: int
    xy: np.ndarray
    crossing_deg: float
    flag: str
    candidates: tuple[EdgeCandidate, ...] = ()
    chosen: int = -1
    curve: np.ndarray = field(default_factory=lambda: np.empty((0, 2)))
    sigma_px: float = float("nan")

    @property
    def found(self) -> bool:
        return bool(np.isfinite(self.xy).all())

    @property
    def trusted(self) -> bool:
        return self.found and not self.flag


@dataclass(frozen=True)
class OutlineMatch:
    """An outline point matched in every camera.

    Attributes
    ----------
    reference : int; the clicked camera
    click : ndarray (2,); where the user clicked, px
    views : tuple of ViewMatch, one per camera (the reference's ``xy`` is the snapped click)
    X : ndarray (3,), mm; triangulated from the reference and the trusted matches (NaN if
        fewer than two)
    error_mm : float; RMS 3D error estimate of X (from the click's localisation error and each
        other view's across its edge: `OutlineMatcher._triangulate`)
    used : tuple of int; the cameras X comes from
    message : str; "" if the point was matched, else why not (nothing is placed then)
    kind : str; the clicked edge's kind ("line" or "step"; "" if unknown)
    """

    reference: int
    click: np.ndarray
    views: tuple[ViewMatch, ...]
    X: np.ndarray
    error_mm: float
    used: tuple[int, ...]
    message: str = ""
    kind: str = ""

    @property
    def ok(self) -> bool:
        return not self.message

    @property
    def xy(self) -> np.ndarray:
        """(n_cameras, 2) px, NaN where there is no match."""
        return np.stack([v.xy for v in self.views])

    @property
    def crossing_deg(self) -> np.ndarray:
        return np.array([v.crossing_deg for v in self.views])

    @property
    def flags(self) -> tuple[str, ...]:
        return tuple(v.flag for v in self.views)


def _look(strength: float, ref_strength: float) -> float:
    """Appearance cost of a candidate edge: 2 ln(its contrast / the clicked edge's)^2."""
    if not (strength > 0 and ref_strength > 0):
        return 0.0
    return 2.0 * float(np.log(strength / ref_strength)) ** 2


def sample_polyline(points: np.ndarray, n: int = 10) -> np.ndarray:
    """``n`` points evenly spaced by arc length along a drawn polyline (k, 2) px, ends included.

    Examples
    --------
    >>> sample_polyline(np.array([[0.0, 0.0], [9.0, 0.0]]), 4)[:, 0]
    array([0., 3., 6., 9.])
    """
    p = np.asarray(points, float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"a drawn outline must have shape (k, 2), got {p.shape}")
    p = p[np.isfinite(p).all(1)]
    if n < 1:
        raise InputError(f"the number of outline points must be at least 1, got {n}")
    if len(p) < 2:
        raise InputError("draw along the outline: at least two points are needed")
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] <= 0:
        raise InputError("the drawn outline has no length")
    s = np.linspace(0.0, arc[-1], n) if n > 1 else np.array([arc[-1] / 2])
    return np.stack([np.interp(s, arc, p[:, 0]), np.interp(s, arc, p[:, 1])], -1)


class OutlineMatcher:
    """Matches outline points clicked in one camera into the others.

    Parameters
    ----------
    rig : CameraRig
    min_crossing_deg : float
        Matches crossing the edge at a shallower angle are flagged (default 15).
    snap_radius_px : float
        A click is snapped to an edge at most this far away (default 4 px); farther is
        refused.
    min_gradient : float
        Smallest edge contrast, as a fraction of full scale per px.
    max_candidates : int
        Edges kept per epipolar curve.
    min_coherence : float
        Matches where the edge's direction is this ill-defined (a corner, a junction) are
        flagged (default 0.8; 0 turns the check off).
    """

    def __init__(
        self,
        rig: CameraRig,
        *,
        min_crossing_deg: float = DEFAULT_MIN_CROSSING_DEG,
        snap_radius_px: float = 4.0,
        min_gradient: float = DEFAULT_MIN_GRADIENT,
        max_candidates: int = 24,
        min_coherence: float = DEFAULT_MIN_COHERENCE,
    ) -> None:
        if rig is None:
            raise InputError("outline matching needs a calibration: load or compute one first")
        if rig.n_cameras < 2:
            raise InputError("outline matching needs at least two calibrated cameras")
        self.rig = rig
        self.min_crossing_deg = float(min_crossing_deg)
        self.snap_radius_px = float(snap_radius_px)
        self.min_gradient = float(min_gradient)
        self.max_candidates = int(max_candidates)
        self.min_coherence = float(min_coherence)
        self._ray_memo: dict[tuple[int, bytes], np.ndarray] = {}

    # ---------------------------------------------------------------- helpers
    def _images(self, images, frame=None) -> EdgeImages:
        return (
            images if isinstance(images, EdgeImages) else EdgeImages(self.rig, images, frame=frame)
        )

    def _threshold(self, ims: EdgeImages, k: int) -> float:
        return max(self.min_gradient * ims.scale(k), 6.0 * ims.noise(k) * 0.35)

    def snap(self, images, camera: int | str, xy, *, radius_px: float | None = None):
        """The edge point nearest ``xy`` in ``camera`` within the snap radius, or None."""
        ims = self._images(images)
        k = self.rig.index(camera)
        if not ims.available(k):
            return None
        radius = self.snap_radius_px if radius_px is None else radius_px
        sil = ims.silhouette(k)
        if sil is not None:
            return snap_to_boundary(
                ims.image(k),
                sil,
                np.asarray(xy, float),
                threshold=self._threshold(ims, k),
                noise=ims.noise(k),
                radius=radius,
            )
        r = find_edge_near(
            ims.image(k),
            np.asarray(xy, float),
            threshold=self._threshold(ims, k),
            radius=self.snap_radius_px if radius_px is None else radius_px,
            noise=ims.noise(k),
        )
        return r

    def _along_curves(
        self, ims: EdgeImages, i: int, ref_xys: list
    ) -> list[tuple[dict[int, np.ndarray], dict[int, list[EdgeCandidate]], dict[int, str]]]:
        """Each snapped click's (px, in camera ``i``) epipolar curves in the other cameras,
        the edges along them and why a camera has none: (curves, candidates, notes) per
        click. The crossings of every click's curves are refined together (one pass of array
        operations for all of them, each curve's numbers the same as alone)."""
        rig = self.rig
        out = []
        with_sil: list[tuple[int, int]] = []  # (click, camera)
        plain: list[tuple[int, int]] = []
        rays = np.array([self._click_ray(i, xy) for xy in ref_xys]).reshape(-1, 3)
        curves_in = {
            k: rig.epipolar_curves(i, np.asarray(ref_xys), k, n_samples=_CURVE_SAMPLES, rays=rays)
            for k in range(rig.n_cameras)
            if k != i
        }
        for p in range(len(ref_xys)):
            curves: dict[int, np.ndarray] = {}
            cands: dict[int, list[EdgeCandidate]] = {}
            notes: dict[int, str] = {}
            for k in range(rig.n_cameras):
                if k == i:
                    continue
                curve = curves_in[k][p]
                curves[k] = curve
                cands[k] = []
                if len(curve) < 2:
                    notes[k] = f"the epipolar curve misses {rig.names[k]}'s image"
                elif not ims.available(k):
                    notes[k] = f"no image for {rig.names[k]}"
                # Where a camera has a silhouette, only the curve's crossings of its boundary
                # are candidates (a vein inside the wing is never the outline); elsewhere
                # every edge.
                elif ims.silhouette(k) is not None:
                    with_sil.append((p, k))
                else:
                    plain.append((p, k))
            out.append((curves, cands, notes))
        found_at: dict[tuple[int, int], list[EdgeCandidate]] = {}
        if with_sil:  # all the cameras' crossings refined together
            got_b = boundaries_candidates(
                [ims.image(k) for _, k in with_sil],
                [ims.silhouette(k) for _, k in with_sil],  # type: ignore[misc]  # with_sil
                [out[p][0][k] for p, k in with_sil],
                thresholds=[self._threshold(ims, k) for _, k in with_sil],
                noises=[ims.noise(k) for _, k in with_sil],
            )
            for pk, c in zip(with_sil, got_b, strict=True):
                found_at[pk] = c[: self.max_candidates]
        if plain:
            got = curves_candidates(
                [ims.image(k) for _, k in plain],
                [out[p][0][k] for p, k in plain],
                thresholds=[self._threshold(ims, k) for _, k in plain],
                noises=[ims.noise(k) for _, k in plain],
                max_candidates=self.max_candidates,
                fit_lines=False,
            )
            found_at.update(zip(plain, got, strict=True))
        for (p, k), c in sorted(found_at.items()):
            out[p][1][k] = c
            if not c:
                out[p][2][k] = f"no edge along the epipolar curve in {rig.names[k]}"
        return out

    # ----------------------------------------------------------------- match
    def match(
        self,
        images,
        camera: int | str,
        xy,
        *,
        snap: bool = True,
        frame: int | None = None,
        _snapped=None,
        _along=None,
        _prior=None,
    ) -> OutlineMatch:
        """Match one outline point clicked at ``xy`` (px) in ``camera``.

        Parameters
        ----------
        images : EdgeImages or sequence of 2D arrays (None where missing), one per camera
        camera : index or name of the clicked camera
        xy : (2,) px
        snap : bool
            Snap the click to the edge under it first (default). If False the click is
            taken as it is (it must still be near an edge).

        Returns
        -------
        OutlineMatch; ``ok`` is False (and nothing is matched) when the click is not near an
        edge or its image is missing.
        """
        ims = self._images(images, frame)
        rig = self.rig
        i = rig.index(camera)
        click = np.asarray(xy, float).reshape(2)
        n = rig.n_cameras
        nan2 = np.full(2, np.nan)
        empty = tuple(ViewMatch(k, nan2.copy(), np.nan, "") for k in range(n))

        def failed(msg: str) -> OutlineMatch:
            views = tuple(replace(v, flag=msg) for v in empty)
            return OutlineMatch(i, click, views, np.full(3, np.nan), np.nan, (), msg)

        if not np.isfinite(click).all() or not rig[i].in_image(click):
            return failed(
                f"the click {tuple(np.round(click, 1))} is outside {rig.names[i]}'s image"
            )
        if not ims.available(i):
            return failed(f"no image for {rig.names[i]}")
        sn = self.snap(ims, i, click) if _snapped is None else _snapped
        if sn is None:
            if ims.silhouette(i) is not None:
                return failed(
                    f"no wing outline found within {self.snap_radius_px:g} px of the click "
                    f"in {rig.names[i]} (its edge on the background; a vein is not): click "
                    "on the margin or just outside it"
                )
            return failed(
                f"no edge within {self.snap_radius_px:g} px of the click in "
                f"{rig.names[i]}: click on the wing's outline"
            )
        ref_xy, feat, _ = sn
        if not snap:
            ref_xy = click
        ref_sigma = feat.sigma_px
        # Without a silhouette the click may have snapped to a vein inside the wing: the
        # stored point must show the doubt (it joins the review queue).
        ref_flag = "" if ims.silhouette(i) is not None else UNCHECKED_FLAG
        # Candidates along each other camera's epipolar curve.
        curves, cands, notes = self._along_curves(ims, i, [ref_xy])[0] if _along is None else _along
        lone_flag: dict[int, str] = {}
        sils = [ims.silhouette(k) if k != i and ims.available(k) else None for k in range(n)]
        chosen = self._choose(i, ref_xy, cands, feat.kind, feat.strength, sils, _prior)
        alone = self._lone_camera(ims, i, ref_xy, cands, chosen)
        if alone is not None:
            chosen, lone_flag = alone
        # The chosen lines' centres fitted (`edges.fit_candidates`); the choice itself does
        # not need it (its gate is several tenths of a pixel).
        ks = list(chosen)
        fitted = fit_candidates([ims.image(k) for k in ks], [cands[k][chosen[k]] for k in ks])
        # Front-lit, onto the blurred margin's fit (all the chosen ones at once).
        fitted = fit_front_lit_candidates(
            [ims.image(k) for k in ks], [ims.silhouette(k) for k in ks], fitted
        )
        for k, fc in zip(ks, fitted, strict=True):
            cands[k] = list(cands[k])
            cands[k][chosen[k]] = fc
        views = []
        for k in range(n):
            if k == i:
                views.append(
                    ViewMatch(
                        k, ref_xy.copy(), np.nan, ref_flag, (), -1, np.empty((0, 2)), ref_sigma
                    )
                )
                continue
            ck = cands[k]
            j = chosen.get(k, -1)
            order = list(range(len(ck)))
            if j >= 0:
                order.remove(j)
                order.insert(0, j)
            ordered = tuple(ck[m] for m in order)
            if j < 0:
                flag = notes.get(k) or (
                    f"no edge in {rig.names[k]} agrees with the other cameras" if ck else ""
                )
                views.append(ViewMatch(k, nan2.copy(), np.nan, flag, ordered, -1, curves[k]))
                continue
            best = ordered[0]
            views.append(
                ViewMatch(
                    k,
                    best.xy.copy(),
                    best.crossing_deg,
                    lone_flag.get(k, ""),
                    ordered,
                    0,
                    curves[k],
                    best.sigma_px,
                )
            )
        return self._edge_on_click(
            ims,
            self._unmatched_why(
                self._off_the_wing(
                    ims,
                    self._finish(
                        OutlineMatch(
                            i, click, tuple(views), np.full(3, np.nan), np.nan, (), kind=feat.kind
                        )
                    ),
                )
            ),
            sn[2],
        )

    def _edge_on_click(self, ims: EdgeImages, m: OutlineMatch, normal) -> OutlineMatch:
        """Flag the other views where the clicked view sees the wing edge-on at the click
        (narrower than `EDGE_ON_PX` across it): its ray runs along the wing and meets its
        outline elsewhere too, where the other cameras agree just as well (on
        hoverfly_junctions seed 6, frame 140, every such view matched another stretch of
        the outline, 6-320 px off, unflagged). The point has no 3D position then."""
        from wingdigitizer.tracking import edges

        i = m.reference
        sil = ims.silhouette(i)
        if sil is None or normal is None:
            return m
        xy = m.views[i].xy
        n = np.asarray(normal, float).reshape(2)
        w = wing_width(sil, xy, n)
        if not w < EDGE_ON_PX:
            return m
        # A sliver in the image too: beyond it the frame is back to what lies outside the
        # click (the background). Where the wing covers the background in nearly every
        # frame (near the root) the background model keeps its membrane, and the
        # silhouette is only the marginal vein, a few px wide, on a broad wing: there the
        # frame beyond is the membrane (on locust_marked 141 grey levels against 217
        # outside and 85 on the vein).
        t = np.array([-6.0, *np.arange(0.0, w + 1e-9, 0.5), w + 1.5])
        prof = edges._across(ims.image(i), xy[None], n[None], t)[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            lp = np.log(np.maximum(prof, 1e-6))
        if not np.isfinite(lp).all():
            return m
        contrast = np.max(np.abs(lp[1:-1] - lp[0]))
        if not abs(lp[-1] - lp[0]) < _EDGE_ON_BEYOND * contrast:
            return m
        names = self.rig.names
        why = (
            f"{names[i]} sees the wing edge-on at the click ({w:.1f} px across < "
            f"{EDGE_ON_PX:g}): its ray runs along the wing; click in a view where it is broad"
        )
        views = tuple(
            replace(v, flag=why) if v.camera != i and v.found and not v.flag else v for v in m.views
        )
        return replace(m, views=views, X=np.full(3, np.nan), error_mm=np.nan, used=())

    def _unmatched_why(self, m: OutlineMatch) -> OutlineMatch:
        """A view without a match says how far its edges are from where the other cameras
        place the point (a misread edge a few px off, or nothing near: the wing edge-on,
        hidden, or its silhouette missing there), or that no two views agree on one."""
        names = self.rig.names
        views = list(m.views)
        for k, v in enumerate(views):
            base = f"no edge in {names[k]} agrees with the other cameras"
            if k == m.reference or v.found or not v.candidates or not v.flag.startswith(base):
                continue
            if len(m.used) >= 2 and np.isfinite(m.X).all():
                uv = self.rig[k].project(m.X[None])[0]
                d = min(float(np.hypot(*(c.xy - uv))) for c in v.candidates)
                pair = "+".join(names[q] for q in m.used)
                why = (
                    f": the nearest of its {len(v.candidates)} edges on the curve is "
                    f"{d:.1f} px from where {pair} place the point"
                )
            else:
                why = ": no two views agree on one point"
            views[k] = replace(v, flag=base + why)  # (again after an edit: the point moved)
        return replace(m, views=tuple(views))

    def _off_the_wing(self, ims: EdgeImages, m: OutlineMatch) -> OutlineMatch:
        """A 3D point checked against the silhouettes of the cameras it does not come from:
        the right point projects onto the wing, or within `_OFF_WING_REACH_PX` of its boundary,
        in every camera that has a silhouette (where the body hides the wing it projects onto
        the body, which is silhouette too: no evidence either way; only the background is).
        Where it falls on the background of one, the matched views' edges are other ones on
        the same epipolar curves (at another depth): they are flagged and the point has no
        3D position. (On le_veins seed 0 the two largest errors were such pairs from the
        click and one other view, 148 px and 28 px off; the check flags them, and 3 right
        views whose silhouette in the third camera lacks the wing's margin by 2-4 px. At the
        wing's root two other views can agree on its other margin: on le_veins seeds 2 and 8
        (every 20th frame) 4 and 4 unflagged views 18-25 px off, from the click and two other
        views, whose 3D point fell 6-8 px onto the background of the fourth camera.)"""
        if len(m.used) < 2 or not np.isfinite(m.X).all():
            return m
        i = m.reference
        disc = _REACH_DISC
        names = self.rig.names
        for q in range(self.rig.n_cameras):
            if q in m.used or not ims.available(q):
                continue
            sil = ims.silhouette(q)
            uv = self.rig[q].project(m.X[None])[0]
            if sil is None or not (np.isfinite(uv).all() and self.rig[q].in_image(uv)):
                continue
            # Where q's curve crosses no boundary at all, q's silhouette may lack the wing
            # there (a faint front-lit membrane): the wider reach. Where it crosses some,
            # the silhouette along it is there: `_LONE_REACH_PX`, as for a lone camera.
            reach = _LONE_REACH_PX if m.views[q].candidates else _OFF_WING_REACH_PX
            near = disc[np.hypot(disc[:, 0], disc[:, 1]) <= reach + 1e-9]
            if np.nan_to_num(sil.level(uv[None] + near), nan=2.0).max() > 1.0:
                continue
            pair = "+".join(names[k] for k in m.used)
            only = " only" if len(m.used) == 2 else ""
            why = (
                f"its 3D point (from {pair}{only}) falls off the wing in {names[q]}: "
                f"another edge on the curve"
            )
            views = [
                replace(v, flag=why) if v.camera in m.used and v.camera != i else v for v in m.views
            ]
            return replace(m, views=tuple(views), X=np.full(3, np.nan), error_mm=np.nan, used=())
        return m

    def _lone_camera(
        self,
        ims: EdgeImages,
        i: int,
        ref_xy: np.ndarray,
        cands: dict[int, list[EdgeCandidate]],
        chosen: dict[int, int],
    ) -> tuple[dict[int, int], dict[int, str]] | None:
        """Where only one other camera sees an edge along its curve (of three or more: the
        wing edge-on or hidden in the rest) and it sees several, `_choose` could only take
        the strongest. The rest's silhouettes still tell: the 3D point of the right
        candidate projects onto the wing (or within `_LONE_REACH_PX` of its boundary) in
        every other camera with a silhouette. Returns the choice and its flag (the camera's
        view flagged when the silhouettes do not single one out), or None where this does
        not apply (a two-camera rig: nothing to check against)."""
        others = [k for k in cands if cands[k]]
        if self.rig.n_cameras <= 2 or len(others) != 1 or len(cands[others[0]]) < 2:
            return None
        k = others[0]
        checks = [
            q
            for q in range(self.rig.n_cameras)
            if q not in (i, k) and ims.silhouette(q) is not None
        ]
        if not checks:
            return None
        X = self._depths(i, ref_xy, [(k, c.xy) for c in cands[k]])  # (m, 3)
        r = _LONE_REACH_PX
        ring = np.array([[0, 0], [r, 0], [-r, 0], [0, r], [0, -r], [r, r], [-r, -r], [r, -r]])
        ok = np.isfinite(X).all(1)
        for q in checks:
            sil = ims.silhouette(q)
            assert sil is not None
            uv = self.rig[q].project(X)  # (m, 2)
            lev = sil.level(uv[:, None, :] + ring[None])  # (m, 8)
            ok &= np.nan_to_num(lev, nan=0.0).max(1) > 1.0
        names = self.rig.names
        if int(ok.sum()) == 1:
            return {k: int(np.flatnonzero(ok)[0])}, {}
        j = chosen.get(k, -1)
        why = (
            f"only {names[k]} sees an edge of the {len(cands[k])} along its curve the other "
            f"cameras' silhouettes allow: unconfirmed"
            if ok.any()
            else f"no edge along {names[k]}'s curve lies on the other cameras' silhouettes"
        )
        return ({k: j} if j >= 0 else {}), ({k: why} if j >= 0 else {})

    def _choose(
        self,
        i: int,
        ref_xy: np.ndarray,
        cands: dict[int, list[EdgeCandidate]],
        ref_kind: str,
        ref_strength: float,
        sils: Sequence[Silhouette | None] | None = None,
        prior: tuple[np.ndarray, float] | None = None,
        _changed: list[bool] | None = None,
    ) -> dict[int, int]:
        """Index of the chosen candidate per camera (absent: none).

        A hypothesis is a candidate in one camera (a depth along the click's ray). It is
        supported by each other camera with a candidate where it projects (within the
        gate), and more so by a candidate that looks like the clicked edge (a line where a
        vein was clicked, a step where a silhouette was): a ray that grazes the body meets
        its silhouette consistently in every view, but the body's edge is a step. Between
        hypotheses with the same support the smaller cost wins: the squared distances in
        standard deviations plus, per candidate, ``2 ln(contrast / clicked contrast)^2``
        (a ray that runs along the wing meets fine veins consistently too, but they are
        fainter than the outline).

        Where a step was clicked (the silhouette's boundary) and ``sils`` gives the other
        cameras' silhouettes, a camera none of whose candidates lies where a hypothesis
        projects still lends it `_BOUNDARY_SUPPORT` if its silhouette's boundary passes
        there (its curve runs along the margin), once some candidate supports it.

        ``prior`` (3D point mm, spacing mm): where the click's neighbours along the outline
        put its point and how far apart they are (`_continuation`); where the chosen depth
        does not continue their curve, the depths that do gain a vote
        (`_continuation_vote`).
        """
        rig = self.rig
        hyps = [(k, m) for k, c in cands.items() for m in range(len(c))]
        if not hyps:
            return {}
        others = [k for k in cands if cands[k]]
        if len(others) == 1:  # two cameras: nothing to check against; the strongest alike edge
            k = others[0]
            return {k: int(np.argmax([(c.kind == ref_kind, c.strength) for c in cands[k]]))}
        # Hypotheses come from steep crossings where there are any: along a shallow one the
        # depth is ill-determined.
        steep = [(k, m) for k, m in hyps if cands[k][m].crossing_deg >= self.min_crossing_deg]
        gen = steep or hyps
        X = self._depths(i, ref_xy, [(k, cands[k][m].xy) for k, m in gen])
        proj = rig.project(X)  # (n, H, 2)
        sn = _SIGMA_ACROSS_PX
        H = len(gen)
        h_sin = np.sin(np.radians(np.maximum([cands[k][m].crossing_deg for k, m in gen], 3.0)))
        var_h = (sn / h_sin) ** 2
        h_cam = np.array([k for k, _ in gen])
        support = np.zeros(H)
        cost = np.array([_look(cands[k][m].strength, ref_strength) for k, m in gen])
        strength = np.array([cands[k][m].strength for k, m in gen])
        alike = np.array([1.0 if cands[k][m].kind == ref_kind else 0.5 for k, m in gen])
        nearest = {}
        for q in others:  # every hypothesis against camera q's candidates at once
            cq = cands[q]
            cxy = np.array([c.xy for c in cq])
            c_sin = np.sin(np.radians(np.maximum([c.crossing_deg for c in cq], 3.0)))
            c_look = np.array([_look(c.strength, ref_strength) for c in cq])
            c_alike = np.array([1.0 if c.kind == ref_kind else 0.5 for c in cq])
            # A shallow crossing (its position along the curve uncertain by 1 / sin angle)
            # or an ill-defined edge direction (a corner) agrees with almost any depth within
            # its wide gate: a weaker vote than a steep, well-defined edge's, but two of them
            # outweigh one. (Full support: on le_veins seed 0 two unflagged matches 16 and
            # 43 px off, on forewing_patches one 65 px off, won on one shallow candidate's
            # support over a steep one's; on fly_bare_edge seed 0 one click went the other
            # way: a steep pair 40 px off won over a steep view only a shallow one confirmed.)
            c_coh = np.array([c.coherence for c in cq])
            c_alike *= np.where(
                c_coh < self.min_coherence,
                _CORNER_SUPPORT,
                np.where(c_sin >= np.sin(np.radians(self.min_crossing_deg)), 1.0, _WEAK_SUPPORT),
            )
            d2 = np.sum((proj[q][:, None, :] - cxy[None]) ** 2, -1)  # (H, m)
            z2 = d2 / (_SIGMA_MODEL_PX**2 + var_h[:, None] + (sn / c_sin[None]) ** 2)
            z2 = np.where(np.isfinite(z2), z2, np.inf)
            r = np.argmin(z2, axis=1)
            zr = z2[np.arange(H), r]
            inside = (zr <= _GATE**2) & (h_cam != q)
            support += np.where(inside, c_alike[r], 0.0)
            cost += np.where(inside, zr + c_look[r], np.where(h_cam != q, _GATE**2, 0.0))
            strength += np.where(inside, np.array([c.strength for c in cq])[r], 0.0)
            nearest[q] = (r, inside)
        if ref_kind == "step" and sils is not None:
            support += self._boundary_support(i, proj, sils, h_cam, support, nearest)
        ok = np.isfinite(X).all(1)
        if not ok.any():
            return {}

        def pick(
            support: np.ndarray, extra: float | np.ndarray = 0.0
        ) -> tuple[int, dict[int, int]]:
            score = support * alike + extra
            # Best: most support, then least cost, then strongest (lexicographic).
            order = sorted(np.flatnonzero(ok), key=lambda h: (score[h], -cost[h], strength[h]))
            best = int(order[-1])
            if score[best] == 0:
                # No camera agrees with any other: refuse to guess between several edges.
                return -1, {}
            k, m = gen[best]
            assign = {k: m}
            for q, (r, inside) in nearest.items():
                if inside[best]:
                    assign[q] = int(r[best])
            return best, assign

        best, best_assign = pick(support)
        if prior is not None and best >= 0:
            extra = self._continuation_vote(
                i, ref_xy, X, ok, support, gen, best, best_assign, prior
            )
            first = best_assign
            if extra.any():
                best, best_assign = pick(support, extra)
            if _changed is not None:  # (`match_many`: whether to match the click again)
                _changed.append(best_assign != first)
        return best_assign

    def _continuation_vote(
        self,
        i: int,
        ref_xy: np.ndarray,
        X: np.ndarray,
        ok: np.ndarray,
        support: np.ndarray,
        gen: list[tuple[int, int]],
        best: int,
        best_assign: dict[int, int],
        prior: tuple[np.ndarray, float],
    ) -> np.ndarray:
        """`_CONTINUE_SUPPORT` per hypothesis (H,) where the chosen one (``best``) does not
        continue the click's neighbours' curve: ``prior`` is (the 3D point they predict,
        mm; the clicks' spacing there, mm). Where the chosen depth along the click's ray
        lies farther from the predicted one than `_CONTINUE_REACH` times the spacing, the
        hypotheses within it, outside the chosen assignment and already supported by some
        camera (the continuation is never the only support), gain the vote."""
        Xp, spacing = prior
        o = self.rig[i].perspective_centre
        d = self._click_ray(i, ref_xy).reshape(3)
        lam = (np.where(ok[:, None], X, 0.0) - o) @ d
        lam_p = float((np.asarray(Xp, float).reshape(3) - o) @ d)
        off = np.abs(lam - lam_p)
        reach = _CONTINUE_REACH * float(spacing)
        extra = np.zeros(len(gen))
        if not (np.isfinite(lam_p) and reach > 0 and off[best] > reach):
            return extra
        other = np.array([best_assign.get(k, -1) != m for k, m in gen])
        extra[ok & other & (support > 0) & (off <= reach)] = _CONTINUE_SUPPORT
        return extra

    def _boundary_support(
        self,
        i: int,
        proj: np.ndarray,
        sils: Sequence[Silhouette | None],
        h_cam: np.ndarray,
        support: np.ndarray,
        nearest: dict[int, tuple[np.ndarray, np.ndarray]],
    ) -> np.ndarray:
        """`_BOUNDARY_SUPPORT` per hypothesis (H,) from each camera whose silhouette's
        boundary passes within `_ON_BOUNDARY_DISC` of its projection (``proj``, (n, H, 2))
        where no candidate of that camera does, for hypotheses some candidate supports."""
        extra = np.zeros(len(h_cam))
        backed = support > 0
        if not backed.any():
            return extra
        for q, sil in enumerate(sils):
            if q == i or sil is None:
                continue
            free = backed & (h_cam != q)
            if q in nearest:
                free &= ~nearest[q][1]
            if not free.any():
                continue
            lev = sil.level(proj[q][free][:, None, :] + _ON_BOUNDARY_DISC[None])
            seen = np.isfinite(lev).all(1)  # (the image's border is no boundary)
            lev = np.where(seen[:, None], lev, 0.0)
            lo, hi = _ON_BOUNDARY_LEVELS
            on = seen & (lev.min(1) < lo) & (lev.max(1) > hi)
            extra[np.flatnonzero(free)[on]] += _BOUNDARY_SUPPORT
        return extra

    def _click_ray(self, i: int, xy: np.ndarray) -> np.ndarray:
        """Camera i's unit ray through ``xy`` (`Camera.rays`), kept for the last
        `_RAY_MEMO` points asked (a click's curves, depths and 3D point all start from it;
        `propose` and `match_many` find every click's curves before matching any)."""
        key = (i, np.asarray(xy, float).reshape(2).tobytes())
        memo = self._ray_memo
        hit = memo.get(key)
        if hit is None:
            if len(memo) >= _RAY_MEMO:
                memo.pop(next(iter(memo)))
            hit = memo[key] = self.rig[i].rays(np.asarray(xy, float).reshape(2))
        return hit

    def _depths(self, i: int, ref_xy: np.ndarray, hyps: list[tuple[int, np.ndarray]]) -> np.ndarray:
        """The point (H, 3) mm on the click's ray nearest each hypothesis's ray.

        A candidate lies on the epipolar curve, so its ray meets the click's ray: the
        closed-form nearest point of two rays is the two-view triangulation, without the
        iterations of `CameraRig.triangulate` (this runs for every candidate of a click).
        """
        rig = self.rig
        ci = rig[i]
        o1, d1 = ci.perspective_centre, self._click_ray(i, ref_xy)
        X = np.full((len(hyps), 3), np.nan)
        by_cam: dict[int, list[int]] = {}
        for h, (k, _xy) in enumerate(hyps):
            by_cam.setdefault(k, []).append(h)
        for k, hs in by_cam.items():
            ck = rig[k]
            d2 = ck.rays(np.array([hyps[h][1] for h in hs]))  # (m, 3)
            w0 = o1 - ck.perspective_centre
            b = d2 @ d1
            dd = np.einsum("ij,ij->i", d2, d2)
            d = d1 @ w0
            e = d2 @ w0
            den = (d1 @ d1) * dd - b * b
            with np.errstate(divide="ignore", invalid="ignore"):
                lam = (b * e - dd * d) / den
            X[hs] = o1 + lam[:, None] * d1
            X[np.array(hs)[~(lam > 0)]] = np.nan  # behind the clicked camera
        return X

    def _finish(self, m: OutlineMatch) -> OutlineMatch:
        """Flags for shallow crossings, the 3D point and its error estimate."""
        rig = self.rig
        n = rig.n_cameras
        i = m.reference
        views = list(m.views)
        shallow = [
            v.camera
            for v in views
            if v.camera != i and v.found and v.crossing_deg < self.min_crossing_deg
        ]
        corner = [
            v.camera
            for v in views
            if v.camera != i
            and v.found
            and v.camera not in shallow
            and v.chosen >= 0
            and v.candidates[v.chosen].coherence < self.min_coherence
        ]
        # The same edge looks alike in every view: a vein is a line in each, a silhouette a
        # step. A step where a line was clicked is another edge (the body's silhouette at the
        # root, the membrane's border beside the vein): on the demo (8 frames) all 6 such
        # trusted steep matches were wrong. (A line where a step was clicked is let pass: a click beside
        # a vein may snap to the membrane's border while the other views see the vein.)
        unlike = [
            v.camera
            for v in views
            if v.camera != i
            and v.found
            and m.kind == "line"
            and v.camera not in shallow
            and v.camera not in corner
            and v.chosen >= 0
            and v.candidates[v.chosen].kind == "step"
        ]
        # The edge placed less certainly than the budget (front-lit, the blurred-margin fit's
        # uncertainty: `outline_silhouette.fit_front_lit_candidates`).
        vague = [
            v.camera
            for v in views
            if v.camera != i
            and v.found
            and v.camera not in shallow
            and v.camera not in corner
            and v.camera not in unlike
            and v.chosen >= 0
            and v.candidates[v.chosen].edge_sigma_px > MAX_EDGE_SIGMA_PX
        ]
        good = [
            v.camera
            for v in views
            if v.camera != i
            and v.found
            and v.camera not in shallow
            and v.camera not in corner
            and v.camera not in unlike
            and v.camera not in vague
        ]
        full = self._triangulate(i, views, tuple(sorted([i] + good))) if len(good) >= 3 else None
        odd = self._odd_one_out(i, views, good, full)
        if odd is not None:
            good.remove(odd[0])
        used = tuple(sorted([i] + good)) if good else ()
        # A corner's edge is where the well-defined views place it: trusted then.
        confirmed = self._confirmed_corners(i, views, used, corner)
        if confirmed:
            corner = [k for k in corner if k not in confirmed]
            good = sorted(good + confirmed)
            used = tuple(sorted([i] + good))
            full = None  # the 3D point again, with them
        if used:
            best_pair = max(good, key=lambda k: np.nan_to_num(views[k].crossing_deg, nan=90.0))
            pair_txt = f"3D from {rig.names[i]}+{rig.names[best_pair]}"
        else:
            pair_txt = "no camera pair crosses the edge steeply enough"
        for k in shallow:
            v = views[k]
            views[k] = replace(
                v,
                flag=f"shallow crossing {v.crossing_deg:.1f} deg "
                f"(< {self.min_crossing_deg:g}); {pair_txt}",
            )
        for k in corner:
            v = views[k]
            coh = v.candidates[v.chosen].coherence
            views[k] = replace(
                v,
                flag=f"edge direction ill-defined (coherence {coh:.2f} < "
                f"{self.min_coherence:g}: a corner or a junction); "
                f"{pair_txt}",
            )
        for k in unlike:
            views[k] = replace(
                views[k], flag=f"a step where a line was clicked: another edge; {pair_txt}"
            )
        for k in vague:
            ck = views[k].candidates[views[k].chosen]
            sg = ck.edge_sigma_px
            how = (
                f"+-{sg:.2f} px > {MAX_EDGE_SIGMA_PX:g}"
                if np.isfinite(sg)
                else ck.edge_note or "the blurred-margin fit found no edge"
            )
            views[k] = replace(
                views[k],
                flag=f"edge position uncertain ({how}: a blurred or narrow margin); {pair_txt}",
            )
        if odd is not None:
            k, d, z = odd
            views[k] = replace(
                views[k],
                flag=f"disagrees with the other cameras: {d:.1f} px "
                f"({z:.1f} sd) from where they place it; "
                f"{pair_txt}",
            )
        stale = (
            "shallow",
            "edge direction ill-defined",
            "disagrees with the other cameras",
            "a step where a line",
            "its 3D point (from",
            "edge position uncertain",
        )
        flagged = (
            set(shallow)
            | set(corner)
            | set(unlike)
            | set(vague)
            | ({odd[0]} if odd is not None else set())
        )
        for k in range(n):  # hand-placed or cycled views lose stale flags that no longer apply
            v = views[k]
            if v.found and k not in flagged and v.flag.startswith(stale):
                views[k] = replace(v, flag="")
        X = np.full(3, np.nan)
        err = np.nan
        if len(used) >= 2:
            X, err, _ = (
                full if (full is not None and odd is None) else self._triangulate(i, views, used)
            )
        return replace(m, views=tuple(views), X=X, error_mm=err, used=used)

    def _confirmed_corners(
        self, i: int, views: list[ViewMatch], used: tuple[int, ...], corner: list[int]
    ) -> list[int]:
        """The corner views (edge direction ill-defined) that lie within `_CORNER_AGREE_PX`
        of where the 3D point from the click and at least two other trusted views projects.

        At a corner or a junction one direction describes the edge poorly, so the crossing
        angle and the edge's position across it are ill-defined; but where two or more
        well-defined views and the click fix the point, a corner view that lies where they
        place it is the same point. On the corpus (5 sequences, seeds 0-8, every 20th frame)
        64 of the 115 steep corner flags were on right views; 36 corner views lay within
        0.5 px of such a point, 35 of them right (the other joined a point already wrong:
        another of its views misread 1.6 px off). With the click and one other view only,
        wrong pairs 20-23 px off still lay within 0.6-1.1 px of their corner views: not
        taken."""
        if len(used) < 3 or not corner:
            return []
        X, _, _ = self._triangulate(i, views, used)
        if not np.isfinite(X).all():
            return []
        out = []
        for k in corner:
            uv = self.rig[k].project(X[None])[0]
            if float(np.hypot(*(uv - views[k].xy))) <= _CORNER_AGREE_PX:
                out.append(k)
        return out

    def _odd_one_out(self, i: int, views: list[ViewMatch], good: list[int], full):
        """The matched view the others disagree with, if any: (camera, px, sd) or None.

        With the click and three or more other views, each automatically matched view is
        predicted from the rest (triangulated without it, projected): a view farther from
        its prediction than `_ODD_SD` standard deviations (its own error along the curve
        and the prediction's, from the covariance) is a wrong edge, typically where the
        wing is seen edge-on and its two margins run a few pixels apart, or where the body
        meets the outline. One wrong view inflates the others' misfits too, so the suspect is
        the view without which the rest agree best (the smallest chi^2), and only it is
        taken out. The solutions without one view are one Gauss-Newton step from the full
        one (``full``: `_triangulate`'s, with its linearization).
        """
        if len(good) < 3 or full is None or not np.all(np.isfinite(full[0])):
            return None
        lin = full[2]
        best = None
        for k in good:
            if views[k].chosen < 0:  # placed by hand: trusted as placed
                continue
            rest = [row for row in lin if row[0] != k]
            own = next((row for row in lin if row[0] == k), None)
            if own is None:
                continue
            H = sum(A.T @ A / sg**2 for _, A, r, sg, _ in rest)
            g = sum(A.T @ r / sg**2 for _, A, r, sg, _ in rest)
            try:
                Hi = np.linalg.inv(H)
            except np.linalg.LinAlgError:
                continue
            delta = -Hi @ g
            chi2 = float(sum(np.sum((r + A @ delta) ** 2) / sg**2 for _, A, r, sg, _ in rest))
            dof = sum(len(r) for _, _, r, _, _ in rest) - 3
            if dof >= 1 and chi2 / dof > 1.0:
                Hi = Hi * (chi2 / dof)
            _, _, _, _, (uv0, J2) = own
            dv = uv0 + J2 @ delta - views[k].xy
            d = float(np.linalg.norm(dv))
            u = dv / max(d, 1e-12)
            s2 = (
                float(u @ J2 @ Hi @ J2.T @ u)
                + float(np.nan_to_num(views[k].sigma_px, nan=0.5)) ** 2
            )
            if best is None or chi2 < best[3]:
                best = (k, d, d / np.sqrt(s2), chi2)
        if best is None or not best[2] > _ODD_SD:
            return None
        return best[:3]

    def _triangulate(self, i: int, views: list[ViewMatch], used: tuple[int, ...]):
        """The 3D point of a match, its RMS error estimate (mm) and its linearization.

        The click is a point (its localisation error ``sigma_px`` either way); every other
        view's match is an *edge* point: what it measures is only that the 3D point projects
        onto the edge there, to the edge's localisation error across it (the fitted
        profile's, at least `edges._SIGMA_FLOOR_PX`). Along the epipolar curve that error
        is ``1 / sin(crossing angle)`` times larger: the propagation carries it, since an
        edge crossed obliquely constrains the depth along the click's ray only weakly.
        A hand-placed position is a point (0.5 px). Gauss-Newton from the rays' nearest
        point; the covariance is the inverse of the normal matrix, scaled up by the
        residuals' chi^2 per degree of freedom where there are any and it exceeds 1 (never
        claim less than the views' disagreement shows). The linearization at the solution
        is a list of (camera, A, residual, sigma, (pixel, d pixel / dX)) per view, ``A`` the
        residual's derivative (1 x 3 for an edge, 2 x 3 for a point).
        """
        rig = self.rig
        fail: tuple[np.ndarray, float, list] = (np.full(3, np.nan), np.nan, [])
        rows: list[tuple[int, np.ndarray, np.ndarray | None, float]] = []
        # (camera, xy, unit direction or None for a point, sigma)
        for k in used:
            v = views[k]
            c = v.candidates[v.chosen] if (k != i and v.chosen >= 0) else None
            if c is not None and c.normal is not None and np.isfinite(c.crossing_deg):
                s_across = max(float(c.sigma_px) * np.sin(np.radians(c.crossing_deg)), 0.1)
                rows.append((k, v.xy, np.asarray(c.normal, float), s_across))
            else:
                s_pt = float(v.sigma_px) if np.isfinite(v.sigma_px) else 0.5
                rows.append((k, v.xy, None, max(s_pt, 0.1)))
        # Start: the nearest point of the click's ray and the steepest crossing's (the
        # Gauss-Newton steps then take in the rest).
        ref_rows = [r for r in rows if r[0] == i]
        other = [r for r in rows if r[0] != i]
        other.sort(key=lambda r: -np.nan_to_num(views[r[0]].crossing_deg, nan=90.0))
        start = (ref_rows + other)[:2]
        A = np.zeros((3, 3))
        b = np.zeros(3)
        for k, xy, _, sg in start:
            d = self._click_ray(k, xy) if k == i else rig[k].rays(xy)
            P = (np.eye(3) - np.outer(d, d)) / sg**2
            A += P
            b += P @ rig[k].perspective_centre
        try:
            X = np.linalg.solve(A, b)
        except np.linalg.LinAlgError:
            return fail
        n_eq = sum(2 if n is None else 1 for _, _, n, _ in rows)
        for _ in range(6):
            H = np.zeros((3, 3))
            g = np.zeros(3)
            chi2 = 0.0
            lin = []
            for k, xy, nrm, sg in rows:
                u, v, du, dv = rig[k].point_jacobian_rows(X[None])
                uv0 = np.array([u[0], v[0]])
                J2 = np.stack([du[0], dv[0]])  # (2, 3)
                r, J = uv0 - xy, J2
                if nrm is not None:
                    r = np.array([nrm @ r])
                    J = (nrm @ J2)[None]
                H += J.T @ J / sg**2
                g += J.T @ r / sg**2
                chi2 += float(r @ r) / sg**2
                lin.append((k, J, r, sg, (uv0, J2)))
            try:
                step = np.linalg.solve(H, g)
            except np.linalg.LinAlgError:
                return fail
            if not np.all(np.isfinite(step)):
                return fail
            if np.linalg.norm(step) < 1e-6:  # mm: a thousandth of the error estimates
                break
            X = X - step
        cov = np.linalg.inv(H)
        dof = n_eq - 3
        if dof >= 1 and chi2 / dof > 1.0:
            cov = cov * (chi2 / dof)
        return X, float(np.sqrt(max(np.trace(cov), 0.0))), lin

    # ------------------------------------------------------------ user edits
    def with_candidate(self, m: OutlineMatch, camera: int | str, index: int) -> OutlineMatch:
        """The match with ``camera``'s position taken from its candidate ``index`` (Tab)."""
        k = self.rig.index(camera)
        v = m.views[k]
        if k == m.reference or not v.candidates:
            return m
        index %= len(v.candidates)
        c = v.candidates[index]
        views = list(m.views)
        views[k] = replace(
            v,
            xy=c.xy.copy(),
            crossing_deg=c.crossing_deg,
            flag="",
            chosen=index,
            sigma_px=c.sigma_px,
        )
        return self._unmatched_why(self._finish(replace(m, views=tuple(views))))

    def next_candidate(self, m: OutlineMatch, camera: int | str) -> OutlineMatch:
        """Cycle ``camera`` to its next candidate (wraps around)."""
        k = self.rig.index(camera)
        v = m.views[k]
        if not v.candidates:
            return m
        return self.with_candidate(m, k, (v.chosen + 1) % len(v.candidates))

    def with_position(self, m: OutlineMatch, camera: int | str, xy) -> OutlineMatch:
        """The match with ``camera``'s position set by hand (a drag): trusted as placed.

        A hand-placed position need not lie on the epipolar curve, so it has no crossing
        angle and is never flagged as shallow.
        """
        k = self.rig.index(camera)
        views = list(m.views)
        xy = np.asarray(xy, float).reshape(2)
        views[k] = replace(
            views[k], xy=xy.copy(), crossing_deg=np.nan, flag="", chosen=-1, sigma_px=0.5
        )
        return self._unmatched_why(self._finish(replace(m, views=tuple(views))))

    # ------------------------------------------------------------- many points
    def match_many(
        self, images, camera: int | str, xys, *, snap: bool = True, frame: int | None = None
    ) -> list[OutlineMatch]:
        """`match` for each of several clicks (k, 2) px in the same camera and frame, **in
        order along the outline** (a drawn stroke's points, the clicks along one margin).

        They lie on one smooth outline, so each click's 3D point continues its neighbours':
        where the other cameras leave the choice between depths open (at the wing's root two
        views agreeing on its other margin), the depth that continues the curve through the
        neighbours' points gains a vote (`_continuation`, `_CONTINUE_REACH`)."""
        ims = self._images(images, frame)
        i = self.rig.index(camera)
        pts = np.asarray(xys, float).reshape(-1, 2)
        # Each click snapped first, then the curves of all of them searched together; a
        # click that cannot be matched goes through `match` alone (it says why).
        snapped: list = [None] * len(pts)
        for p, xy in enumerate(pts):
            if np.isfinite(xy).all() and self.rig[i].in_image(xy) and ims.available(i):
                snapped[p] = self.snap(ims, i, xy)
        go = [p for p in range(len(pts)) if snapped[p] is not None]
        refs = {p: (snapped[p][0] if snap else pts[p]) for p in go}
        along = self._along_curves(ims, i, [refs[p] for p in go])
        todo = dict(zip(go, along, strict=True))
        # (`match` replaces the chosen candidates by their fits: the found ones kept apart)
        kept = {
            p: (c, {k: list(v) for k, v in cd.items()}, dict(nt)) for p, (c, cd, nt) in todo.items()
        }
        out = [
            self.match(ims, i, xy, snap=snap, _snapped=snapped[p], _along=todo[p])
            if p in todo
            else self.match(ims, i, xy, snap=snap)
            for p, xy in enumerate(pts)
        ]
        # Each click again where the continuation of its neighbours changes the choice.
        priors = self._continuation(i, out, [refs.get(p) for p in range(len(pts))])
        sils = [
            ims.silhouette(k) if k != i and ims.available(k) else None
            for k in range(self.rig.n_cameras)
        ]
        for p, prior in priors.items():
            if p not in kept or not out[p].ok:
                continue
            _, cands, _ = kept[p]
            feat = snapped[p][1]
            changed: list[bool] = []
            self._choose(i, refs[p], cands, feat.kind, feat.strength, sils, prior, changed)
            if any(changed):
                c, cd, nt = kept[p]
                along_p = (c, {k: list(v) for k, v in cd.items()}, dict(nt))
                out[p] = self.match(
                    ims, i, pts[p], snap=snap, _snapped=snapped[p], _along=along_p, _prior=prior
                )
        return out

    def _continuation(
        self, i: int, matches: list[OutlineMatch], refs: list[np.ndarray | None]
    ) -> dict[int, tuple[np.ndarray, float]]:
        """Where each click's neighbours along the outline put its 3D point, by click index:
        (point mm, the clicks' spacing there mm). From the matched neighbours' 3D points, a
        polynomial in the arc length of the clicks in the clicked view (``refs``, px; None
        where a click was refused): through the nearest two on each side (degree 2; 1
        through two), or at an end of the stroke through the nearest three on its one side.
        Only where it can be trusted: it must pass within `_CONTINUE_ACROSS` of the spacing
        of the click's own ray (farther, the outline bends between the clicks), and the same
        continuation, without the click, must predict one of its nearest neighbours within
        half `_CONTINUE_REACH` of the spacing (across the wing's tip it does not). Clicks
        without two matched neighbours get none."""
        n = len(matches)
        xy = np.array([np.full(2, np.nan) if r is None else np.asarray(r, float) for r in refs])
        if n < 3:
            return {}
        good = np.array(
            [
                m.ok and np.isfinite(m.X).all() and r is not None
                for m, r in zip(matches, refs, strict=True)
            ]
        )
        t = np.full(n, np.nan)  # arc length along the clicks that were snapped
        seen = np.flatnonzero(np.isfinite(xy).all(1))
        if len(seen):
            t[seen] = np.concatenate(
                [[0.0], np.cumsum(np.linalg.norm(np.diff(xy[seen], axis=0), axis=1))]
            )

        def sides(p: int, skip: int = -1) -> tuple[list[int], list[int]]:
            left = [q for q in range(p - 1, -1, -1) if good[q] and q != skip]
            return left, [q for q in range(p + 1, n) if good[q] and q != skip]

        def predict(p: int, skip: int = -1) -> tuple[np.ndarray, float] | None:
            """(point, spacing) for click p, from its neighbours without ``skip``."""
            left, right = sides(p, skip)
            use = left[:2] + right[:2] if (left and right) else (left or right)[:3]
            if len(use) < 2:
                return None
            tt = t[use] - t[p]
            scale = float(np.max(np.abs(tt)))
            if not scale > 0:
                return None
            P = np.array([matches[q].X for q in use])
            deg = min(2, len(use) - 1)
            coef, *_ = np.linalg.lstsq(np.vander(tt / scale, deg + 1), P, rcond=None)
            # The spacing: between the nearest neighbours either side, or the nearest two on
            # the one side, per interval between them.
            a, b = (left[0], right[0]) if (left and right) else (use[0], use[1])
            spacing = float(np.linalg.norm(matches[a].X - matches[b].X)) / abs(a - b)
            return coef[-1], spacing  # the polynomial at the click (t = 0)

        out: dict[int, tuple[np.ndarray, float]] = {}
        for p in range(n):
            ref = refs[p]
            if ref is None:
                continue
            got = predict(p)
            if got is None:
                continue
            Xp, spacing = got
            # It must pass the click's own ray (camera ``i``): its miss across the ray, which
            # the click measures, shows how the curve bends here; its miss along the ray (the
            # depth the choice is about) is no smaller where it bends.
            v = Xp - self.rig[i].perspective_centre
            d = self._click_ray(i, ref).reshape(3)
            if not np.linalg.norm(v - (v @ d) * d) <= _CONTINUE_ACROSS * spacing:
                continue
            # And the curve is smooth at this spacing where the same continuation (without
            # the click) predicts a nearest neighbour well: not across the wing's tip.
            tol = 0.5 * _CONTINUE_REACH * spacing
            left, right = sides(p)
            for q in left[:1] + right[:1]:
                check = predict(q, skip=p)
                if check is not None and np.linalg.norm(check[0] - matches[q].X) <= tol:
                    out[p] = got
                    break
        return out

    def match_polyline(
        self, images, camera: int | str, polyline, n: int = 10, *, frame: int | None = None
    ) -> list[OutlineMatch]:
        """Space ``n`` points evenly along a drawn outline (k, 2) px and match each."""
        return self.match_many(images, camera, sample_polyline(polyline, n), frame=frame)

    def propose(
        self,
        images,
        X_previous,
        camera: int | str,
        *,
        X_before=None,
        search_px: float = 8.0,
        max_jump_mm: float = 2.0,
        frame: int | None = None,
    ) -> list[OutlineMatch]:
        """Outline points on a new frame from their 3D positions (n, 3) mm on the previous one.

        Each point is predicted (where it was, or, given ``X_before`` from the frame before
        that, moved on at the same velocity), projected into ``camera`` (the reference
        view), snapped to the nearest edge within ``search_px`` there and matched in the
        other cameras. A proposal whose 3D point lands more than ``max_jump_mm`` from the
        prediction is refused (``message`` says so): it has probably jumped to another edge.
        Points without a previous 3D position (NaN) are refused too.
        """
        ims = self._images(images, frame)
        k = self.rig.index(camera)
        X = np.asarray(X_previous, float).reshape(-1, 3)
        if X_before is not None:
            Xb = np.asarray(X_before, float).reshape(-1, 3)
            if Xb.shape != X.shape:
                raise InputError(f"X_before has shape {Xb.shape}, X_previous {X.shape}")
            X = np.where(np.isfinite(Xb), 2 * X - Xb, X)
        uv = self.rig[k].project(X)
        out = []
        n = self.rig.n_cameras

        def refused(p: int, msg: str) -> OutlineMatch:
            views = tuple(ViewMatch(c, np.full(2, np.nan), np.nan, msg) for c in range(n))
            return OutlineMatch(k, uv[p], views, np.full(3, np.nan), np.nan, (), msg)

        # Every point snapped first, then the curves of all of them searched together.
        snapped = [
            self.snap(ims, k, uv[p], radius_px=search_px) if np.isfinite(uv[p]).all() else None
            for p in range(len(X))
        ]
        go = {p: sn[0] for p, sn in enumerate(snapped) if sn is not None}
        along = dict(zip(go, self._along_curves(ims, k, list(go.values())), strict=True))
        for p in range(len(X)):
            if not np.isfinite(uv[p]).all():
                out.append(refused(p, "no 3D position on the previous frame"))
                continue
            sn = snapped[p]
            if sn is None:
                out.append(
                    refused(
                        p,
                        f"no edge within {search_px:g} px of the predicted "
                        f"position in {self.rig.names[k]}",
                    )
                )
                continue
            m = self.match(ims, k, sn[0], _snapped=sn, _along=along[p])  # snapped once, farther
            if m.ok and np.isfinite(m.X).all():
                jump = float(np.linalg.norm(m.X - X[p]))
                if jump > max_jump_mm:
                    m = refused(
                        p,
                        f"the proposal is {jump:.1f} mm from the prediction "
                        f"(> {max_jump_mm:g}): click it",
                    )
            out.append(m)
        return out
