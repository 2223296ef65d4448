"""The interpolating surface ("surface_model": "interpolate") keeps a corrugated fan's folds;
the smooth least-squares field cannot (issue 23)."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.analysis.pipeline import analyze_points
from wingdigitizer.analysis.surface import _interior_coords
from wingdigitizer.analysis.wingdef import wing_definition_from_dict
from wingdigitizer.synthetic.rigs import locust_rig
from wingdigitizer.synthetic.wing import WingScene
from wingdigitizer.synthetic.wing_points import LE_FRACTIONS, TE_FRACTIONS

N_FOLDS = 6  # half-waves across the chord: ridges and valleys alternate
AMPLITUDE = 0.4  # mm, the corrugation's height (the locust hindwing fan: a few tenths of a mm)
VEIN_SPAN = np.linspace(0.05, 0.9, 7)


def _u_folds():
    return (np.arange(N_FOLDS) + 0.5) / N_FOLDS  # chord fractions of the folds (the veins)


def fan(scene: WingScene, frames, s, u):
    """Points of the corrugated fan at wing coordinates (span ``s`` mm, chord fraction ``u``
    from the leading edge): the scene's cambered wing plus ``AMPLITUDE sin(pi N_FOLDS u)``
    along its normal (zero on both edges, extreme on the folds)."""
    s, u = np.broadcast_arrays(np.asarray(s, float), np.asarray(u, float))
    c = scene.leading_edge(s) + u * scene.chord(s)
    X, _, _, n = scene.surface_frame(frames, s, c)
    return X + (AMPLITUDE * np.sin(np.pi * N_FOLDS * u))[..., None] * n


def _points(scene):
    L = scene.span
    names, s, u = ["root", "tip"], [0.0, L], [0.0, 0.0]
    tip_u = (scene.tip_wing[1] - scene.leading_edge(L)) / max(scene.chord(L), 1e-9)
    u[1] = float(np.clip(tip_u, 0, 1)) if np.isfinite(tip_u) else 0.0
    le = [f"le{i}" for i in range(len(LE_FRACTIONS))]
    te = [f"te{i}" for i in range(len(TE_FRACTIONS))]
    names += le + te
    s += [f * L for f in LE_FRACTIONS] + [f * L for f in TE_FRACTIONS]
    u += [0.0] * len(le) + [1.0] * len(te)
    veins = []
    for k, uf in enumerate(_u_folds()):
        v = [f"v{k}_{i}" for i in range(len(VEIN_SPAN))]
        veins.append(v)
        names += v
        s += list(VEIN_SPAN * L)
        u += [uf] * len(v)
    wing = {
        "name": "fan",
        "side": "right",
        "root": "root",
        "tip": "tip",
        "leading_edge": le,
        "trailing_edge": te,
        "veins": veins,
        "chordlines": "perpendicular-to-long-axis",
    }
    return names, np.array(s), np.array(u), wing


def _noisy(X, sigma_px, seed):
    rig = locust_rig()
    F, N, _ = X.shape
    uv = rig.project(X.reshape(-1, 3))
    uv = uv + np.random.default_rng([seed, 2323]).normal(0, sigma_px, uv.shape)
    return rig.reconstruct(uv).X.reshape(F, N, 3)


def _fold_height_errors(scene, result, frames):
    """Height (mm) of the fitted surface minus the true fan's, at points on the folds between
    the digitized vein points (spans 10-85 %), per frame."""
    L = scene.span
    s = np.linspace(0.1, 0.85, 16) * L
    out = []
    for i, f in enumerate(frames):
        surf = result.surfaces[i]
        Y = fan(scene, f, s[:, None], _u_folds()[None, :]).reshape(-1, 3)
        st, xi, eta, chord = _interior_coords(surf, Y)
        out.append((surf.eta(st, xi) - eta) * chord)
    return np.concatenate(out)


@pytest.mark.parametrize(
    "model, sigma", [("interpolate", 0.3), ("interpolate", 0.0), ("smooth", 0.3)]
)
def test_corrugated_fan_folds(model, sigma):
    scene = WingScene(n_beats=1)  # 50 frames of the default flapping
    names, s, u, wing = _points(scene)
    frames = scene.frames
    X = fan(scene, frames[:, None], s[None, :], u[None, :])
    if sigma:
        X = _noisy(X, sigma, seed=3)
    w = wing_definition_from_dict({**wing, "surface_model": model})
    r = analyze_points(names, X, w, fps=scene.fps)
    assert r.valid.all()
    sub = frames[::5].astype(int)
    r_sub = type("R", (), {"surfaces": [r.surfaces[i] for i in sub]})
    e = _fold_height_errors(scene, r_sub, sub)
    rms, p95 = np.sqrt(np.mean(e**2)), np.percentile(np.abs(e), 95)
    if model == "interpolate":
        # Tolerance 50 um RMS at the folds at 0.3 px (the issue). Measured RMS 0.029 mm (95th
        # percentile 0.060) at 0.3 px, 0.027 with another seed, 0.071 at 1 px; 0.021 mm
        # (0.045) on exact points: the vein splines' own error between their 7 points.
        assert rms <= 0.050, (rms, p95)
    else:
        # The smooth 12-coefficient field cannot follow six folds of +-0.4 mm: measured RMS
        # 0.40 mm at 0.3 px and on exact points (it keeps the camber, loses the corrugation).
        assert rms > 0.15, rms
