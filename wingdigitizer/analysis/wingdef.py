"""The wing definition: which digitized points make up a wing, and how to measure it.

A small JSON file (schema in ``docs/wing-definition.md``; examples in
``resources/wings/``) that a script can write. `load_wing_definition` reads and
checks it; `WingDefinition.check_points` checks it against a project's point
names. Every error names the file and the key.

This module only describes a wing; the geometry is in `wingdigitizer.analysis.surface`
and `wingdigitizer.analysis.angles`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from wingdigitizer.errors import InputError

__all__ = [
    "BODY_ROLES",
    "CHORDLINES",
    "INCIDENCE",
    "SURFACE_MODELS",
    "WingDefinition",
    "load_wing_definition",
    "wing_definition_from_dict",
]

CHORDLINES = ("perpendicular-to-long-axis", "parallel-to-sagittal-plane")
_KNOWN = {
    "name",
    "side",
    "root",
    "tip",
    "leading_edge",
    "trailing_edge",
    "veins",
    "surface",
    "chordlines",
    "vertical",
    "body",
    "sagittal_normal",
    "stations",
    "description",
    "incidence",
    "t_hat_from",
    "surface_model",
}
INCIDENCE = ("paper", "long-axis-rotation")
SURFACE_MODELS = ("smooth", "interpolate")
#: The paper's three body points (the body frame, `wingdigitizer.analysis.body`).
BODY_ROLES = ("antennae_base", "labrum_tip", "abdomen_tip")


@dataclass(frozen=True)
class WingDefinition:
    """One wing (see ``docs/wing-definition.md``).

    Attributes
    ----------
    name : str
    side : {"left", "right"}
    root, tip : str
        Point names of the wing hinge and the wing tip.
    leading_edge, trailing_edge : tuple of str
        Outline points in order from root to tip (the tip is appended to both edges).
    veins : tuple of tuple of str
        Each vein's points in order (may be empty).
    surface : tuple of str
        Further points on the wing (vein junctions, markers) that the surface passes near.
    chordlines : str
        One of `CHORDLINES`.
    vertical : ndarray (3,) or None
        Unit vertical in the calibration's world frame; None = not given (world +z is used).
    body : tuple of str
        Body points, anterior first and posterior last (e.g. labrum tip ... abdomen tip): the
        body's long axis runs from the last to the first. With `body_frame`, its three points
        (antennae base, labrum tip, abdomen tip).
    body_frame : dict or None
        ``{"antennae_base": NAME, "labrum_tip": NAME, "abdomen_tip": NAME}`` when ``body`` was
        given as that mapping: body kinematics (pitch, yaw, bank), the sagittal plane from the
        body frame and ``t_hat`` from the tip's anterior reversal in the body frame.
    incidence : str
        One of `INCIDENCE` (`wingdigitizer.analysis.angles`): ``"paper"`` (default) or
        ``"long-axis-rotation"``.
    t_hat_from : dict or None
        ``{"root": NAME, "tip": NAME}`` of the wing that times the beat (the locust's
        hindwing for its forewing), or None (this wing).
    surface_model : str
        One of `SURFACE_MODELS` (`wingdigitizer.analysis.surface`): ``"smooth"`` (default) or
        ``"interpolate"``.
    sagittal_normal : ndarray (3,) or None
        Normal of the sagittal plane (towards the insect's left) if there are no body points;
        None = world +y.
    stations : tuple of float
        Spanwise stations (fractions of the root-to-tip length) for the kinematics table.
    source : str or None
        The file it was read from.
    """

    name: str
    side: str
    root: str
    tip: str
    leading_edge: tuple[str, ...]
    trailing_edge: tuple[str, ...]
    veins: tuple[tuple[str, ...], ...] = ()
    surface: tuple[str, ...] = ()
    chordlines: str = "perpendicular-to-long-axis"
    vertical: np.ndarray | None = None
    body: tuple[str, ...] = ()
    sagittal_normal: np.ndarray | None = None
    stations: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    source: str | None = field(default=None, compare=False)
    body_frame: dict | None = None
    incidence: str = "paper"
    t_hat_from: dict | None = None
    surface_model: str = "smooth"

    @property
    def wing_points(self) -> tuple[str, ...]:
        """Every point of the wing (root, tip, edges, veins, surface), each once, in order."""
        seen: dict[str, None] = {}
        for n in (
            self.root,
            self.tip,
            *self.leading_edge,
            *self.trailing_edge,
            *(p for v in self.veins for p in v),
            *self.surface,
        ):
            seen.setdefault(n, None)
        return tuple(seen)

    @property
    def all_points(self) -> tuple[str, ...]:
        """`wing_points` followed by the body points."""
        extra = list(self.body) + list((self.t_hat_from or {}).values())
        out: dict[str, None] = {}
        for n in extra:
            if n not in self.wing_points:
                out.setdefault(n, None)
        return self.wing_points + tuple(out)

    def check_points(self, available, *, where: str = "the project") -> None:
        """Raise `InputError` if the definition names points that ``available`` lacks."""
        have = set(available)
        missing = [n for n in self.all_points if n not in have]
        if missing:
            shown = ", ".join(repr(m) for m in missing[:8]) + (" ..." if len(missing) > 8 else "")
            raise InputError(
                f"wing {self.name!r} names {len(missing)} point(s) that {where} "
                f"does not have: {shown}",
                path=self.source,
            )

    def to_dict(self) -> dict:
        """JSON-ready dict (the file format)."""
        d = {
            "name": self.name,
            "side": self.side,
            "root": self.root,
            "tip": self.tip,
            "leading_edge": list(self.leading_edge),
            "trailing_edge": list(self.trailing_edge),
            "veins": [list(v) for v in self.veins],
            "surface": list(self.surface),
            "chordlines": self.chordlines,
            "body": dict(self.body_frame) if self.body_frame else list(self.body),
            "stations": list(self.stations),
            "incidence": self.incidence,
            "surface_model": self.surface_model,
        }
        if self.t_hat_from:
            d["t_hat_from"] = dict(self.t_hat_from)
        if self.vertical is not None:
            d["vertical"] = [float(v) for v in self.vertical]
        if self.sagittal_normal is not None:
            d["sagittal_normal"] = [float(v) for v in self.sagittal_normal]
        return d


def _err(msg: str, key: str, source) -> InputError:
    return InputError(f"key {key!r}: {msg}", path=source)


def _name(d: dict, key: str, source) -> str:
    if key not in d:
        raise _err("missing (a point name)", key, source)
    v = d[key]
    if not isinstance(v, str) or not v.strip():
        raise _err(f"must be a point name (a non-empty string), got {v!r}", key, source)
    return v


def _names(d: dict, key: str, source, *, required: bool, min_len: int = 0) -> tuple[str, ...]:
    if key not in d:
        if required:
            raise _err("missing (a list of point names)", key, source)
        return ()
    v = d[key]
    if not isinstance(v, list) or not all(isinstance(x, str) and x.strip() for x in v):
        raise _err(f"must be a list of point names, got {v!r}", key, source)
    if len(v) < min_len:
        raise _err(f"needs at least {min_len} point name(s), got {len(v)}", key, source)
    if len(set(v)) != len(v):
        raise _err("names a point twice", key, source)
    return tuple(v)


def _vector(d: dict, key: str, source) -> np.ndarray | None:
    if key not in d or d[key] is None:
        return None
    v = d[key]
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        a = np.array([])
    if a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) < 1e-12:
        raise _err(f"must be a non-zero 3-vector [x, y, z], got {v!r}", key, source)
    return a / np.linalg.norm(a)


def wing_definition_from_dict(d, *, source: str | os.PathLike | None = None) -> WingDefinition:
    """Build and check a `WingDefinition` from the parsed JSON (``source`` names the file)."""
    src = None if source is None else str(source)
    if not isinstance(d, dict):
        raise InputError("a wing definition must be a JSON object {...}", path=src)
    unknown = sorted(set(d) - _KNOWN)
    if unknown:
        raise InputError(
            f"unknown key(s) {', '.join(map(repr, unknown))} (known: {', '.join(sorted(_KNOWN))})",
            path=src,
        )
    name = d.get("name")
    if not isinstance(name, str) or not name.strip():
        raise _err(f"missing or not a string (the wing's name), got {name!r}", "name", src)
    side = d.get("side")
    if side not in ("left", "right"):
        raise _err(f"must be 'left' or 'right', got {side!r}", "side", src)
    root, tip = _name(d, "root", src), _name(d, "tip", src)
    if root == tip:
        raise _err("root and tip must be different points", "tip", src)
    le = _names(d, "leading_edge", src, required=True, min_len=1)
    te = _names(d, "trailing_edge", src, required=True, min_len=1)
    for key, lst in (("leading_edge", le), ("trailing_edge", te)):
        if root in lst:
            raise _err(
                f"must not contain the root point {root!r} (the edges start after it)", key, src
            )
    if tip in le:
        le = tuple(n for n in le if n != tip)
    if tip in te:
        te = tuple(n for n in te if n != tip)
    if set(le) & set(te):
        raise _err(
            f"shares points with leading_edge: {sorted(set(le) & set(te))}", "trailing_edge", src
        )
    veins_raw = d.get("veins", [])
    if not isinstance(veins_raw, list):
        raise _err("must be a list of lists of point names", "veins", src)
    veins = []
    for i, v in enumerate(veins_raw):
        veins.append(_names({"v": v}, "v", src, required=True, min_len=2))
        if not veins[-1]:
            raise _err(f"vein {i} is empty", "veins", src)
    surface = _names(d, "surface", src, required=False)
    chord = d.get("chordlines", "perpendicular-to-long-axis")
    if chord not in CHORDLINES:
        raise _err(f"must be one of {', '.join(CHORDLINES)}, got {chord!r}", "chordlines", src)
    body_frame = None
    if isinstance(d.get("body"), dict):
        bd = d["body"]
        bad = sorted(set(bd) - set(BODY_ROLES))
        if bad or set(bd) != set(BODY_ROLES):
            raise _err(
                f"as a mapping must have exactly the keys {', '.join(BODY_ROLES)}"
                + (f" (unknown: {', '.join(bad)})" if bad else ""),
                "body",
                src,
            )
        body = tuple(_name(bd, r, src) for r in BODY_ROLES)
        if len(set(body)) != 3:
            raise _err("names a point twice (three different body points are needed)", "body", src)
        body_frame = dict(zip(BODY_ROLES, body, strict=True))
    else:
        body = _names(d, "body", src, required=False)
    if chord == "parallel-to-sagittal-plane" and len(body) == 1:
        raise _err(
            "needs at least two points (anterior first, posterior last) to give the "
            "body's long axis",
            "body",
            src,
        )
    stations = d.get("stations", list(WingDefinition.stations))
    try:
        st = tuple(float(s) for s in stations)
    except (TypeError, ValueError):
        raise _err(
            f"must be a list of numbers in (0, 1], got {stations!r}", "stations", src
        ) from None
    if not st or not all(0.0 < s <= 1.0 for s in st) or list(st) != sorted(set(st)):
        raise _err(f"must be increasing numbers in (0, 1], got {stations!r}", "stations", src)
    incidence = d.get("incidence", "paper")
    if incidence not in INCIDENCE:
        raise _err(f"must be one of {', '.join(INCIDENCE)}, got {incidence!r}", "incidence", src)
    model = d.get("surface_model", "smooth")
    if model not in SURFACE_MODELS:
        raise _err(
            f"must be one of {', '.join(SURFACE_MODELS)}, got {model!r}", "surface_model", src
        )
    t_from = d.get("t_hat_from")
    if t_from is not None:
        if not isinstance(t_from, dict) or set(t_from) != {"root", "tip"}:
            raise _err(
                'must be a mapping {"root": NAME, "tip": NAME} of the wing that '
                f"times the beat, got {t_from!r}",
                "t_hat_from",
                src,
            )
        t_from = {"root": _name(t_from, "root", src), "tip": _name(t_from, "tip", src)}
        if t_from["root"] == t_from["tip"]:
            raise _err("root and tip must be different points", "t_hat_from", src)
    return WingDefinition(
        name=name,
        side=side,
        root=root,
        tip=tip,
        leading_edge=le,
        trailing_edge=te,
        veins=tuple(veins),
        surface=surface,
        chordlines=chord,
        vertical=_vector(d, "vertical", src),
        body=body,
        sagittal_normal=_vector(d, "sagittal_normal", src),
        stations=st,
        source=src,
        body_frame=body_frame,
        incidence=incidence,
        t_hat_from=t_from,
        surface_model=model,
    )


def load_wing_definition(path: str | os.PathLike) -> WingDefinition:
    """Read a wing definition JSON file (or a shipped one by name: ``"locust_hindwing"``).

    Raises
    ------
    InputError
        If the file is missing, is not JSON, or a key is missing or wrong (the message names
        the file and the key).

    Examples
    --------
    >>> from wingdigitizer._resources import resource_path
    >>> wing = load_wing_definition(resource_path("wings", "locust_hindwing.json"))
    >>> wing.side, wing.chordlines
    ('right', 'parallel-to-sagittal-plane')
    """
    from wingdigitizer._resources import shipped_names, shipped_or_path
    from wingdigitizer.validate import read_text

    path = shipped_or_path(path, "wings")
    if not path.exists():
        raise InputError(
            "wing definition file not found (shipped definitions, usable by name: "
            f"{', '.join(shipped_names('wings'))})",
            path=path,
        )
    text = read_text(path, "wing definition", max_bytes=64 * 2**20)
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(
            f"not valid JSON (line {e.lineno}, column {e.colno}: {e.msg})", path=path
        ) from None
    return wing_definition_from_dict(d, source=path)
