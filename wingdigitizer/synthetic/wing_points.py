"""The synthetic wing as a user digitizes it, and its exact sections in the analysis's terms.

`WingScene` (`wingdigitizer.synthetic.wing`) gives markers, tip and outline. A wing
analysis needs more named points: the hinge ("root"), points along the leading and
trailing edges, and along veins. `digitized_layout` names them (the names of
``resources/wings/locust_hindwing.json`` and of the demo project), and
`digitized_positions` gives their exact 3D positions.

`exact_sections` is the ground truth of the analysis: incidence, twist and camber
computed by root finding on the *analytic* surface with the definitions of
`wingdigitizer.analysis.angles` (stations perpendicular to the root-to-tip line, or
parallel to the sagittal plane; incidence by the paper's definition for each, or the
``long-axis-rotation`` one, see `exact_sections`). It is needed
because `WingScene.incidence` uses the scene's own conventions: stations are planes
perpendicular to the straight *pitch axis* (which runs from the hinge along -y at rest, not
through the tip: the tip lies ``tip_chord_offset`` behind it), measured in mm, and incidence is
``asin`` of the chord's vertical component (the angle to the horizontal plane, in
[-90, 90]), not the angle within the section plane between the chord and the horizontal
``h``. The two agree for a wing at rest with its long axis horizontal and the tip on the
pitch axis; during the stroke they differ by several degrees (the tests measure how much).
The sign conventions agree: the scene's positive incidence is leading edge up, its camber
is positive towards the dorsal side (+z at rest).
"""

from __future__ import annotations

import numpy as np

from wingdigitizer.synthetic.wing import WingScene

__all__ = [
    "LE_FRACTIONS",
    "TE_FRACTIONS",
    "VEIN_FRACTIONS",
    "digitized_layout",
    "digitized_positions",
    "exact_sections",
]

#: Spanwise fractions of the clicked leading- and trailing-edge points (denser near the tip,
#: where the outline curves fast, as a user would click them).
LE_FRACTIONS = (0.0, 0.15, 0.3, 0.45, 0.6, 0.72, 0.82, 0.9, 0.96)
TE_FRACTIONS = (0.0, 0.08, 0.16, 0.25, 0.35, 0.45, 0.55, 0.65, 0.74, 0.82, 0.88, 0.93, 0.97)
#: Two longitudinal veins (fraction of the local chord behind the leading edge), 7 points each.
VEIN_FRACTIONS = (0.18, 0.35)
_VEIN_SPAN = np.linspace(0.05, 0.9, 7)


def digitized_layout(scene: WingScene) -> dict[str, object]:
    """Names and wing coordinates of the points a user digitizes on the scene's wing.

    Returns
    -------
    dict
        ``names`` (tuple of str, all points in order), ``wing`` ((n, 2) wing coordinates
        (s, c) mm), and the roles: ``root``, ``tip``, ``leading_edge``, ``trailing_edge``
        (tuples of names, root to tip), ``veins`` (tuple of tuples), ``surface`` (the 30
        markers).
    """
    L = scene.span
    names, coords = ["root"], [(0.0, 0.0)]
    le, te = [], []
    for i, u in enumerate(LE_FRACTIONS):
        le.append(f"le{i + 1:02d}")
        coords.append((u * L, float(scene.leading_edge(u * L))))
    for i, u in enumerate(TE_FRACTIONS):
        te.append(f"te{i + 1:02d}")
        coords.append((u * L, float(scene.trailing_edge(u * L))))
    veins = []
    for k, f in enumerate(VEIN_FRACTIONS):
        v = []
        for i, u in enumerate(_VEIN_SPAN):
            s = u * L
            c = float(scene.leading_edge(s) + f * scene.chord(s))
            v.append(f"v{k + 1}_{i + 1}")
            coords.append((s, c))
        veins.append(tuple(v))
    names += le + te + [n for v in veins for n in v]
    markers = list(scene.marker_names)
    names += markers + ["tip"]
    coords += [tuple(m) for m in scene.marker_wing] + [tuple(scene.tip_wing)]
    return {
        "names": tuple(names),
        "wing": np.array(coords, float),
        "root": "root",
        "tip": "tip",
        "leading_edge": tuple(le),
        "trailing_edge": tuple(te),
        "veins": tuple(veins),
        "surface": tuple(markers),
    }


def digitized_positions(scene: WingScene, frames=None) -> tuple[tuple[str, ...], np.ndarray]:
    """Exact 3D positions of `digitized_layout`'s points: ``(names, X (F, n, 3) mm)``."""
    lay = digitized_layout(scene)
    f = scene.frames if frames is None else np.atleast_1d(np.asarray(frames, float))
    w = lay["wing"]
    X = scene.wing_surface(f[:, None], w[None, :, 0], w[None, :, 1])
    return lay["names"], X


def _bisect(fun, lo, hi, n_iter: int = 44):
    flo = fun(lo)
    for _ in range(n_iter):
        mid = 0.5 * (lo + hi)
        fm = fun(mid)
        left = np.signbit(fm) == np.signbit(flo)
        lo = np.where(left, mid, lo)
        flo = np.where(left, fm, flo)
        hi = np.where(left, hi, mid)
    return 0.5 * (lo + hi)


def exact_sections(
    scene: WingScene,
    frames,
    stations,
    *,
    chordlines: str,
    vertical=(0.0, 0.0, 1.0),
    sagittal_normal=(0.0, 1.0, 0.0),
    n_chord: int = 81,
    definition: str = "paper",
    root=None,
) -> dict[str, np.ndarray]:
    """Incidence, twist and camber of the analytic (right) wing by the analysis's definitions.

    Parameters
    ----------
    frames : array_like (F,)
    stations : array_like (K,)
        Fractions of the hinge-to-tip distance.
    chordlines : str
        ``perpendicular-to-long-axis`` or ``parallel-to-sagittal-plane``.
    sagittal_normal : array_like (3,)
        The sagittal plane's normal towards the insect's left.
    root : array_like (3,) or (F, 3), optional
        The root point (default the scene's hinge; give the digitized root's world position
        per frame for a scene on a moving body).
    definition : {"paper", "long-axis-rotation"}
        The incidence (`wingdigitizer.analysis.angles`, written out again here):
        ``"paper"`` with sagittal chords ``atan2(d . u, d . f)``, ``f = unit(n x z)``,
        ``u = f x n``; with chords perpendicular to the long axis ``atan2(d . z, d . h)``,
        ``h = unit(z x e_s)``; ``"long-axis-rotation"`` ``atan2(d . v, d . h)``,
        ``v = e_s x h``.

    Returns
    -------
    dict
        ``incidence``, ``twist`` (F, K) deg; ``camber`` (F, K) percent; ``chord`` (F, K) mm;
        ``e_s`` (F, 3).
    """
    f = np.atleast_1d(np.asarray(frames, float))
    st = np.atleast_1d(np.asarray(stations, float))
    z = np.asarray(vertical, float)
    root = np.broadcast_to(np.asarray(scene.hinge if root is None else root, float), (len(f), 3))
    tip = scene.tip(f)  # (F, 3)
    L = np.linalg.norm(tip - root, axis=1)
    e_s = (tip - root) / L[:, None]
    if chordlines == "parallel-to-sagittal-plane":
        n = np.broadcast_to(np.asarray(sagittal_normal, float), e_s.shape).copy()
        n *= np.sign(np.sum(n * e_s, 1))[:, None]
    else:
        n = e_s
    ff = np.broadcast_to(f[:, None], (len(f), len(st)))
    nn = n[:, None, :]
    Q = root[:, None, :] + (st[None, :, None] * L[:, None, None]) * e_s[:, None, :]  # (F, K, 3)

    def plane(X):
        return np.sum((X - Q) * nn, -1)

    def on_edge(edge_fn):
        def g(s):
            return plane(scene.wing_surface(ff, s, edge_fn(s)))

        s = _bisect(g, np.zeros(ff.shape), np.full(ff.shape, scene.span))
        return s, edge_fn(s)

    s_le, c_le = on_edge(scene.leading_edge)
    s_te, c_te = on_edge(scene.trailing_edge)
    P_le = scene.wing_surface(ff, s_le, c_le)
    P_te = scene.wing_surface(ff, s_te, c_te)
    cvec = P_le - P_te
    chord = np.linalg.norm(cvec, axis=-1)
    d = cvec / chord[..., None]
    es = e_s[:, None, :]
    h = np.cross(z, es)
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    v = np.cross(es, h)
    if definition == "long-axis-rotation":
        inc = np.degrees(np.arctan2(np.sum(d * v, -1), np.sum(d * h, -1)))
    elif chordlines == "parallel-to-sagittal-plane":
        n_left = np.asarray(sagittal_normal, float) / np.linalg.norm(sagittal_normal)
        fwd = np.cross(n_left, z)
        fwd /= np.linalg.norm(fwd)
        up = np.cross(fwd, n_left)
        inc = np.degrees(np.arctan2(d @ up, d @ fwd))
    else:
        inc = np.degrees(np.arctan2(d @ z, np.sum(d * h, -1)))
    dorsal = np.cross(es, d)
    m = np.cross(nn, d)
    m /= np.linalg.norm(m, axis=-1, keepdims=True)
    m *= np.where(np.sum(m * dorsal, -1) < 0, -1.0, 1.0)[..., None]
    # The section curve: for chordwise coordinates between the two edge crossings, the span
    # coordinate that puts the surface point in the station plane.
    u = np.linspace(0.0, 1.0, n_chord)
    cc = c_le[..., None] + u * (c_te - c_le)[..., None]  # (F, K, n)
    f3 = ff[..., None] + 0 * u
    Q3, n3 = Q[..., None, :], nn[..., None, :]
    s_lo = np.minimum(s_le, s_te)[..., None] - 3.0 + 0 * u
    s_hi = np.maximum(s_le, s_te)[..., None] + 3.0 + 0 * u
    s_sec = _bisect(lambda s: np.sum((scene.wing_surface(f3, s, cc) - Q3) * n3, -1), s_lo, s_hi)
    X = scene.wing_surface(f3, s_sec, cc)
    dev = np.sum((X - P_le[..., None, :]) * m[..., None, :], -1) / chord[..., None]
    i = np.argmax(np.abs(dev), axis=-1)
    camber = 100.0 * np.take_along_axis(dev, i[..., None], -1)[..., 0]
    twist = np.mod(inc - inc[:, :1] + 180.0, 360.0) - 180.0
    return {"incidence": inc, "twist": twist, "camber": camber, "chord": chord, "e_s": e_s}
