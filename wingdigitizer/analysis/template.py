"""A flat 2D wing template: outline, veins and named features in mm (Walker et al. 2009, 2.7).

For wings with few natural features (the seed's hoverflies: 12 vein junctions and
10 outline points per frame) the surface between the tracked points is not
measured; the seed fits "a flat, two-dimensional spline model of the wing veins
and the outline", made from a scanned image of the wing, to the 3D points while
preserving the wing's area. `WingTemplate` is that flat model; the fit is in
`wingdigitizer.analysis.template_fit`.

Template coordinates ``(x, y)`` are mm in the plane of the flat wing: ``x``
spanwise from the root towards the tip, ``y`` chordwise, positive towards the
trailing edge (as `wingdigitizer.synthetic.wing`'s wing coordinates ``(s, c)``).
The spanwise stations of the fitted meshes are lines of constant ``x``, so the
axis should run root to tip; the origin and the sign of ``y`` only name things.

The JSON file format is described in ``docs/wing-template.md``. A template can
also be made from points clicked on a still image of a flat wing with a scale
bar (`template_from_image_clicks`, the headless half of the GUI's dialog).

This module does not fit anything and does not read projects; it checks a
template against a project's point names (`match_feature_names`) but takes the
names as plain strings.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wingdigitizer.errors import InputError

__all__ = [
    "TEMPLATE_FORMAT",
    "WingTemplate",
    "load_template",
    "save_template",
    "template_from_image_clicks",
    "template_from_wing_scene",
    "match_feature_names",
    "example_template_path",
]

TEMPLATE_FORMAT = "wingdigitizer-wing-template"
TEMPLATE_VERSION = 1


def _as_polyline(value, *, what: str, path, min_points: int = 2) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a list of [x, y] pairs of numbers", path=path) from None
    if a.ndim != 2 or a.shape[1] != 2 or len(a) < min_points:
        raise InputError(
            f"{what} must be a list of at least {min_points} [x, y] pairs, got shape {a.shape}",
            path=path,
        )
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what} contains a non-finite coordinate", path=path)
    return a


def _segments_cross(a0, a1, b0, b1) -> np.ndarray:
    """Whether segments a0-a1 cross b0-b1 (broadcast, proper crossings and touches)."""

    def orient(p, q, r):
        return np.sign(
            (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
            - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])
        )

    o1, o2 = orient(a0, a1, b0), orient(a0, a1, b1)
    o3, o4 = orient(b0, b1, a0), orient(b0, b1, a1)
    return (o1 * o2 <= 0) & (o3 * o4 <= 0) & ~((o1 == 0) & (o2 == 0))


def outline_self_crossing(outline: np.ndarray) -> tuple[int, int] | None:
    """The first pair of non-adjacent edges of a closed polygon that cross, or None.

    Edge ``i`` joins vertex ``i`` to vertex ``i + 1`` (the last edge closes the polygon).
    """
    p = np.asarray(outline, float)
    n = len(p)
    a0, a1 = p, np.roll(p, -1, axis=0)
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))  # the closing edge touches edge 0
    i, j = i[keep], j[keep]
    hit = _segments_cross(a0[i], a1[i], a0[j], a1[j])
    if not np.any(hit):
        return None
    k = int(np.argmax(hit))
    return int(i[k]), int(j[k])


def polygon_area(outline: np.ndarray) -> float:
    """Area (mm^2) enclosed by a closed polygon (shoelace), positive."""
    x, y = np.asarray(outline, float).T
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def point_in_polygon(points: np.ndarray, outline: np.ndarray) -> np.ndarray:
    """Whether points (..., 2) lie inside the closed polygon (even-odd rule), bool (...)."""
    pts = np.asarray(points, float)
    q = pts.reshape(-1, 2)
    a, b = np.asarray(outline, float), np.roll(np.asarray(outline, float), -1, axis=0)
    inside = np.zeros(len(q), bool)
    for (x0, y0), (x1, y1) in zip(a, b, strict=True):
        if y0 == y1:
            continue
        cond = (y0 > q[:, 1]) != (y1 > q[:, 1])
        xc = x0 + (q[:, 1] - y0) * (x1 - x0) / (y1 - y0)
        inside ^= cond & (q[:, 0] < xc)
    return inside.reshape(pts.shape[:-1])


@dataclass(frozen=True)
class WingTemplate:
    """A flat wing: closed outline, veins and named features, mm in the wing plane.

    Attributes
    ----------
    name : str
        Free text, e.g. "Eristalis tenax, female 3, right wing".
    outline : ndarray of shape (P, 2), mm
        Closed polygon, the first point not repeated, not crossing itself.
    features : dict of str -> ndarray (2,), mm
        Named landmarks (vein junctions, marks); names match the project's point names.
    veins : dict of str -> ndarray of shape (m, 2), mm
        Open polylines of the veins (drawn in overlays; not fitted to anything).
    source : dict
        Provenance (image file, scale bar, who clicked it); kept as given.

    Examples
    --------
    >>> t = WingTemplate("square", [[0, 0], [10, 0], [10, 5], [0, 5]], {"a": [2, 2]})
    >>> round(t.area, 6), t.feature_names, t.span_range
    (50.0, ('a',), (0.0, 10.0))
    """

    name: str
    outline: np.ndarray
    features: Mapping[str, np.ndarray]
    veins: Mapping[str, np.ndarray] = field(default_factory=dict)
    source: Mapping = field(default_factory=dict)
    path: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        p = self.path
        outline = _as_polyline(self.outline, what="outline", path=p, min_points=3)
        crossing = outline_self_crossing(outline)
        if crossing is not None:
            i, j = crossing
            raise InputError(
                f"outline crosses itself (edge {i} from point {i} crosses edge {j} "
                f"from point {j}); a wing outline must be a simple closed curve",
                path=p,
            )
        if polygon_area(outline) <= 0:
            raise InputError("outline encloses no area", path=p)
        if not isinstance(self.features, Mapping) or len(self.features) == 0:
            raise InputError("features: a template needs named features (at least one)", path=p)
        feats = {}
        for name, xy in self.features.items():
            if not isinstance(name, str) or not name.strip() or name != name.strip():
                raise InputError(f"features: bad feature name {name!r}", path=p)
            a = _as_polyline([xy], what=f"features[{name!r}]", path=p, min_points=1)[0]
            feats[name] = a
        inside = point_in_polygon(np.array(list(feats.values())), outline)
        outside = [n for n, ok in zip(feats, inside, strict=True) if not ok]
        if outside and len(outside) == len(feats):
            raise InputError(
                f"features: none of the features lies inside the outline "
                f"(e.g. {outside[0]!r}); are the units or axes mixed up?",
                path=p,
            )
        veins = {}
        for name, line in dict(self.veins).items():
            veins[str(name)] = _as_polyline(line, what=f"veins[{name!r}]", path=p)
        object.__setattr__(self, "outline", outline)
        object.__setattr__(self, "features", feats)
        object.__setattr__(self, "veins", veins)
        object.__setattr__(self, "source", dict(self.source))
        object.__setattr__(self, "name", str(self.name))

    # ------------------------------------------------------------ properties
    @property
    def feature_names(self) -> tuple[str, ...]:
        """Feature names in file order (the column order of `feature_xy`)."""
        return tuple(self.features)

    @property
    def feature_xy(self) -> np.ndarray:
        """Feature positions (n_features, 2), mm, in `feature_names` order."""
        return np.array([self.features[n] for n in self.features])

    @property
    def area(self) -> float:
        """Area enclosed by the outline, mm^2."""
        return polygon_area(self.outline)

    @property
    def span_range(self) -> tuple[float, float]:
        """Smallest and largest ``x`` of the outline (root and tip stations), mm."""
        return float(self.outline[:, 0].min()), float(self.outline[:, 0].max())

    @property
    def perimeter(self) -> float:
        """Length of the closed outline, mm."""
        d = np.diff(np.vstack([self.outline, self.outline[:1]]), axis=0)
        return float(np.linalg.norm(d, axis=1).sum())

    def chord_at(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Leading- and trailing-edge ``y`` (smallest and largest) at stations ``x``, mm.

        Stations outside `span_range` are clipped to it.
        """
        x = np.clip(np.asarray(x, float), *self.span_range)
        a, b = self.outline, np.roll(self.outline, -1, axis=0)
        x0, x1 = a[:, 0], b[:, 0]
        lo, hi = np.minimum(x0, x1), np.maximum(x0, x1)
        xx = x.reshape(-1, 1)
        on = (xx >= lo) & (xx <= hi)
        dx = np.where(x1 != x0, x1 - x0, 1.0)
        t = np.clip(np.where(x1 != x0, (xx - x0) / dx, 0.0), 0.0, 1.0)
        y = a[:, 1] + t * (b[:, 1] - a[:, 1])
        yv = np.where(x1 != x0, y, np.maximum(a[:, 1], b[:, 1]))  # vertical edge: both ends
        yv_lo = np.where(x1 != x0, y, np.minimum(a[:, 1], b[:, 1]))
        le = np.where(on, yv_lo, np.inf).min(axis=1)
        te = np.where(on, yv, -np.inf).max(axis=1)
        return le.reshape(x.shape), te.reshape(x.shape)

    def outline_samples(self, spacing: float) -> np.ndarray:
        """The closed outline resampled at about ``spacing`` mm (vertices kept), (n, 2)."""
        a, b = self.outline, np.roll(self.outline, -1, axis=0)
        out = []
        for p, q in zip(a, b, strict=True):
            k = max(1, int(math.ceil(np.linalg.norm(q - p) / spacing)))
            u = np.arange(k)[:, None] / k
            out.append(p + u * (q - p))
        return np.vstack(out)

    # ---------------------------------------------------------- derivations
    def with_features(self, names: Iterable[str]) -> WingTemplate:
        """A copy keeping only the named features (in the order given)."""
        names = list(names)
        missing = [n for n in names if n not in self.features]
        if missing:
            raise InputError(
                f"features: the template has no feature {missing[0]!r}", path=self.path
            )
        return WingTemplate(
            self.name,
            self.outline,
            {n: self.features[n] for n in names},
            self.veins,
            self.source,
            path=self.path,
        )

    def to_dict(self) -> dict:
        """The template as JSON-ready values (the file format of `save_template`)."""
        return {
            "format": TEMPLATE_FORMAT,
            "version": TEMPLATE_VERSION,
            "name": self.name,
            "units": "mm",
            "outline": np.round(self.outline, 6).tolist(),
            "features": {n: np.round(v, 6).tolist() for n, v in self.features.items()},
            "veins": {n: np.round(v, 6).tolist() for n, v in self.veins.items()},
            "source": self.source,
        }


# ------------------------------------------------------------------- JSON I/O
def _require(d: Mapping, key: str, path, where: str = "") -> object:
    if key not in d:
        raise InputError(f"missing key {where}{key!r}", path=path)
    return d[key]


def _scale_px_per_mm(scale, path) -> float:
    """px per mm from a JSON ``scale`` block: ``px_per_mm`` or a bar ``bar_px`` + ``bar_mm``."""
    if not isinstance(scale, Mapping):
        raise InputError("scale must be an object with px_per_mm, or bar_px and bar_mm", path=path)
    if "px_per_mm" in scale:
        v = scale["px_per_mm"]
    else:
        bar = _as_polyline(
            _require(scale, "bar_px", path, "scale."), what="scale.bar_px", path=path
        )
        if len(bar) != 2:
            raise InputError("scale.bar_px must be the two ends of the scale bar", path=path)
        length = _require(scale, "bar_mm", path, "scale.")
        if not isinstance(length, int | float) or not length > 0:
            raise InputError(
                f"scale.bar_mm must be a positive length in mm, got {length!r}", path=path
            )
        v = float(np.linalg.norm(bar[1] - bar[0])) / float(length)
    if not isinstance(v, int | float) or not (v > 0 and math.isfinite(v)):
        raise InputError(f"scale: px per mm must be a positive number, got {v!r}", path=path)
    return float(v)


def template_from_dict(d: Mapping, *, path: str | os.PathLike | None = None) -> WingTemplate:
    """Build a template from the JSON structure (see ``docs/wing-template.md``)."""
    p = None if path is None else str(path)
    if not isinstance(d, Mapping):
        raise InputError("a wing template must be a JSON object", path=p)
    fmt = d.get("format", TEMPLATE_FORMAT)
    if fmt != TEMPLATE_FORMAT:
        raise InputError(f"format is {fmt!r}, not {TEMPLATE_FORMAT!r}", path=p)
    version = d.get("version", TEMPLATE_VERSION)
    if version != TEMPLATE_VERSION:
        raise InputError(
            f"version {version!r} is not supported (this program reads version {TEMPLATE_VERSION})",
            path=p,
        )
    units = d.get("units", "mm")
    outline = _as_polyline(_require(d, "outline", p), what="outline", path=p, min_points=3)
    feats_raw = _require(d, "features", p)
    if not isinstance(feats_raw, Mapping) or not feats_raw:
        raise InputError("features must be a non-empty object of name: [x, y]", path=p)
    veins_raw = d.get("veins", {})
    if not isinstance(veins_raw, Mapping):
        raise InputError("veins must be an object of name: [[x, y], ...]", path=p)
    feats = {
        n: _as_polyline([v], what=f"features[{n!r}]", path=p, min_points=1)[0]
        for n, v in feats_raw.items()
    }
    veins = {n: _as_polyline(v, what=f"veins[{n!r}]", path=p) for n, v in veins_raw.items()}
    source = dict(d.get("source", {}))
    if units == "px":
        if "scale" not in d:
            raise InputError(
                "units are 'px' but the key 'scale' is missing: give the scale "
                "bar (scale.bar_px and scale.bar_mm) or scale.px_per_mm",
                path=p,
            )
        ppm = _scale_px_per_mm(d["scale"], p)
        axis = d.get("axis")
        root = tip = None
        if axis is not None:
            if not isinstance(axis, Mapping):
                raise InputError("axis must be an object with root and tip", path=p)
            root = _as_polyline(
                [_require(axis, "root", p, "axis.")], what="axis.root", path=p, min_points=1
            )[0]
            tip = _as_polyline(
                [_require(axis, "tip", p, "axis.")], what="axis.tip", path=p, min_points=1
            )[0]
        xform = _image_to_wing(ppm, root, tip, bool(d.get("mirror", False)), p)
        outline = xform(outline)
        feats = {n: xform(v[None])[0] for n, v in feats.items()}
        veins = {n: xform(v) for n, v in veins.items()}
        source = {**source, "scale_px_per_mm": ppm, "units_in_file": "px"}
    elif units != "mm":
        raise InputError(f"units must be 'mm' or 'px', got {units!r}", path=p)
    return WingTemplate(str(d.get("name", "")), outline, feats, veins, source, path=p)


def load_template(path: str | os.PathLike) -> WingTemplate:
    """Read a wing template JSON file (``docs/wing-template.md``)."""
    from wingdigitizer._resources import shipped_names, shipped_or_path
    from wingdigitizer.validate import read_text

    path = shipped_or_path(path, "templates")
    if not path.exists():
        raise InputError(
            "no such wing template file (shipped templates, usable by name: "
            f"{', '.join(shipped_names('templates'))})",
            path=path,
        )
    text = read_text(path, "wing template", max_bytes=64 * 2**20)
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(
            f"not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})", path=path
        ) from None
    return template_from_dict(d, path=path)


def save_template(template: WingTemplate, path: str | os.PathLike) -> Path:
    """Write ``template`` as JSON (in mm) atomically; returns the path."""
    from wingdigitizer.io.atomic import write_text_atomic

    text = json.dumps(template.to_dict(), indent=1)
    # One [x, y] pair per line: a readable file, and diffs that show which point moved.
    text = re.sub(r"\[\s+(-?[0-9.eE+-]+),\s+(-?[0-9.eE+-]+)\s+\]", r"[\1, \2]", text)
    return write_text_atomic(path, text + "\n", kind="json", what="wing template")


def example_template_path(name: str = "locust_hindwing") -> Path:
    """Path of a shipped example template: ``"locust_hindwing"`` or ``"hoverfly_wing"``."""
    from wingdigitizer._resources import resource_path

    return resource_path("templates", f"{name}.json")


# ------------------------------------------------------------ from an image
def _image_to_wing(px_per_mm: float, root, tip, mirror: bool, path):
    """Map image pixels (x right, y down) to template mm: root at 0, root->tip along +x.

    ``y`` is the image's own second axis turned with it (down on the screen when the tip
    points right), so a right wing photographed dorsal side up with its root on the left has
    its trailing edge at +y; ``mirror`` flips ``y`` (left wings, ventral views).
    """
    if root is None or tip is None:
        origin, e1 = np.zeros(2), np.array([1.0, 0.0])
    else:
        origin = np.asarray(root, float)
        d = np.asarray(tip, float) - origin
        n = float(np.linalg.norm(d))
        if not n > 0:
            raise InputError("axis: the root and the tip are the same point", path=path)
        e1 = d / n
    e2 = np.array([-e1[1], e1[0]])
    sign = -1.0 if mirror else 1.0

    def xform(pts):
        q = (np.asarray(pts, float) - origin) / px_per_mm
        return np.stack([q @ e1, sign * (q @ e2)], -1)

    return xform


def template_from_image_clicks(
    *,
    outline_px: Sequence,
    features_px: Mapping[str, Sequence[float]],
    scale_bar_px: Sequence,
    scale_bar_mm: float | None,
    root_px: Sequence[float] | None = None,
    tip_px: Sequence[float] | None = None,
    veins_px: Mapping[str, Sequence] | None = None,
    mirror: bool = False,
    name: str = "",
    image: str | None = None,
) -> WingTemplate:
    """A template (mm) from points clicked on a still image of a flat wing with a scale bar.

    Parameters
    ----------
    outline_px : (P, 2) pixels
        Points clicked around the wing outline, in order (not repeating the first).
    features_px : dict of name -> (2,) pixels
        Clicked features; names as the project's point names.
    scale_bar_px : (2, 2) pixels
        The two ends of the scale bar as clicked.
    scale_bar_mm : float
        The bar's known length, mm.
    root_px, tip_px : (2,) pixels, optional
        The wing root and tip: the template's ``x`` axis runs from root to tip. Without them
        the image axes are kept (x right, y down), the origin at pixel (0, 0).
    veins_px : dict of name -> (m, 2) pixels, optional
    mirror : bool
        Flip the chordwise axis (see `_image_to_wing`).
    name, image : str
        Free text; the image file is recorded in ``source``.

    Examples
    --------
    >>> t = template_from_image_clicks(
    ...     outline_px=[[100, 100], [300, 100], [300, 150], [100, 150]],
    ...     features_px={"a": [150, 120]}, scale_bar_px=[[0, 500], [100, 500]],
    ...     scale_bar_mm=5.0, root_px=[100, 100], tip_px=[300, 100])
    >>> round(t.area, 6), t.features["a"].tolist()
    (25.0, [2.5, 1.0])
    """
    where = image or "image"
    if scale_bar_mm is None:
        raise InputError(
            "no scale: click both ends of the scale bar and give its length in mm", path=where
        )
    bar = np.asarray(scale_bar_px, float) if scale_bar_px is not None else np.empty((0, 2))
    if bar.shape != (2, 2) or not np.all(np.isfinite(bar)):
        raise InputError("the scale bar needs both of its ends clicked", path=where)
    d = {
        "format": TEMPLATE_FORMAT,
        "version": TEMPLATE_VERSION,
        "name": name,
        "units": "px",
        "scale": {"bar_px": bar.tolist(), "bar_mm": float(scale_bar_mm)},
        "outline": np.asarray(outline_px, float).tolist(),
        "features": {k: np.asarray(v, float).tolist() for k, v in features_px.items()},
        "veins": {k: np.asarray(v, float).tolist() for k, v in (veins_px or {}).items()},
        "mirror": bool(mirror),
        "source": {
            "image": image,
            "scale_bar_px": bar.tolist(),
            "scale_bar_mm": float(scale_bar_mm),
        },
    }
    if (root_px is None) != (tip_px is None):
        raise InputError("click both the wing root and the tip (or neither)", path=where)
    if root_px is not None and tip_px is not None:  # both or neither (checked above)
        d["axis"] = {"root": list(map(float, root_px)), "tip": list(map(float, tip_px))}
    return template_from_dict(d, path=image)


# ----------------------------------------------------------------- matching
def match_feature_names(
    template: WingTemplate,
    point_names: Sequence[str],
    *,
    outline_names: Iterable[str] = (),
) -> list[int]:
    """Column of each template feature among a project's points; raise if they do not match.

    The project's points other than ``outline_names`` (its arbitrary outline points, which
    are matched by closest point, not by name) must be exactly the template's features.

    Returns
    -------
    list of int
        ``point_names.index(f)`` for each ``f`` in ``template.feature_names``.
    """
    names = list(point_names)
    outl = set(outline_names)
    project = [n for n in names if n not in outl]
    missing = [n for n in template.feature_names if n not in project]
    extra = [n for n in project if n not in template.features]
    if missing or extra:
        parts = [
            f"the template has {len(template.features)} features and the project "
            f"{len(project)} (non-outline) points"
        ]
        if missing:
            parts.append(
                f"not in the project: {', '.join(missing[:6])}"
                + (" ..." if len(missing) > 6 else "")
            )
        if extra:
            parts.append(
                f"not in the template: {', '.join(extra[:6])}" + (" ..." if len(extra) > 6 else "")
            )
        raise InputError(
            "features do not match the project's points: " + "; ".join(parts), path=template.path
        )
    return [names.index(n) for n in template.feature_names]


# ------------------------------------------------------------ synthetic wing
def template_from_wing_scene(
    scene=None, *, n_outline: int = 160, features: Sequence[str] | None = None
) -> WingTemplate:
    """The flat planform of `wingdigitizer.synthetic.wing.WingScene` as a template.

    Template coordinates are the scene's wing coordinates ``(s, c)``; the features are its
    markers ``m01``..``m30`` and ``tip`` (the demo project's point names), or those named,
    which may include ``root``: the hinge at ``(0, 0)`` (the demo's root point), which pins
    the root edge of the fit where no marker lies (docs/wing-template.md).
    """
    from wingdigitizer.synthetic.wing import WingScene

    scene = WingScene() if scene is None else scene
    feats = {n: xy for n, xy in zip(scene.marker_names, scene.marker_wing, strict=True)}
    feats["tip"] = scene.tip_wing
    if features is not None and "root" in features:
        feats["root"] = np.zeros(2)  # the hinge: wing coordinates (0, 0)
    if features is not None:
        feats = {n: feats[n] for n in features}
    names = ["longitudinal_1", "longitudinal_2"] + [f"fan_{i}" for i in range(1, 8)]
    veins = dict(zip(names, scene.veins_wing(24), strict=True))
    return WingTemplate(
        "locust hindwing (synthetic planform, wingdigitizer.synthetic.wing)",
        scene.outline_wing(n_outline),
        feats,
        veins,
        {
            "made_by": "wingdigitizer.analysis.template.template_from_wing_scene",
            "scene": {
                k: v
                for k, v in scene.to_dict().items()
                if k
                in (
                    "span",
                    "root_chord",
                    "root_narrowing",
                    "leading_edge_offset",
                    "tip_chord_offset",
                )
            },
        },
    )


#: How far the template's size may differ from the measured wing's (a factor either way)
#: before the fit is refused: a wing template is bent, never stretched, so a factor of 2
#: is already a wrong file or wrong units (mm vs m: 1000).
MAX_SCALE_MISMATCH = 2.0


def check_template_scale(template: WingTemplate, X: np.ndarray, *, source: object = None) -> float:
    """Compare the template's feature distances with the measured 3D ones; return their ratio.

    ``X`` is (n_frames, n_features, 3) mm, columns in the template's feature order. The
    median over frames and feature pairs of measured / template distance must be within
    a factor `MAX_SCALE_MISMATCH` of 1 (bending shortens chords a little, never by half),
    else `InputError`: the template is in other units or for another wing.
    """
    F = np.asarray([template.features[n] for n in template.feature_names], float)
    X = np.asarray(X, float)
    if len(F) < 2 or X.ndim != 3 or X.shape[1] != len(F):
        return float("nan")
    i, j = np.triu_indices(len(F), 1)
    d_t = np.linalg.norm(F[i] - F[j], axis=-1)
    with np.errstate(invalid="ignore"):
        d_m = np.linalg.norm(X[:, i] - X[:, j], axis=-1)
    ok = np.isfinite(d_m) & (d_t > 0)[None]
    if not ok.any():
        return float("nan")
    ratio = float(np.median((d_m / np.where(d_t > 0, d_t, 1.0))[ok]))
    if not (1 / MAX_SCALE_MISMATCH <= ratio <= MAX_SCALE_MISMATCH):
        bigger = "smaller" if ratio > 1 else "larger"
        factor = ratio if ratio > 1 else 1 / ratio
        raise InputError(
            f"the wing template is {factor:.3g} times {bigger} than the wing "
            "measured in the project (median distance between its features); "
            "wrong units or another wing's template? A template is bent, never "
            "stretched",
            path=source,
        )
    return ratio
