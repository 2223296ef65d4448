"""Body kinematics, the wing in the body frame and t_hat from the anterior reversal, against
a synthetic free flight with exact truth (issue 23)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from wingdigitizer.analysis.angles import wrap_deg
from wingdigitizer.analysis.body import body_frame, body_kinematics
from wingdigitizer.analysis.pipeline import analyze_points
from wingdigitizer.analysis.wingdef import wing_definition_from_dict
from wingdigitizer.errors import InputError
from wingdigitizer.synthetic.rigs import locust_rig
from wingdigitizer.synthetic.wing import WingScene
from wingdigitizer.synthetic.wing_points import digitized_layout, digitized_positions

# Body points in the scene's (tethered) frame: x forward, y left, z up; mid(antennae base,
# labrum tip) lies on the x axis ahead of the abdomen tip, the antennae base dorsal, 4 mm
# from the labrum tip (a locust's head; the bank and z_b rest on that distance).
BODY_POINTS = {
    "antennae_base": (20.0, 0.0, 2.0),
    "labrum_tip": (20.0, 0.0, -2.0),
    "abdomen_tip": (-30.0, 0.0, 0.0),
}


def _rot(yaw, pitch, bank):
    """R = Rz(yaw) Ry(-pitch) Rx(bank), (F, 3, 3), angles deg: pitch nose up, bank left up."""
    y, p, b = (np.radians(np.asarray(a, float)) for a in (yaw, pitch, bank))
    cy, sy, cp, sp, cb, sb = np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(b), np.sin(b)
    one, zero = np.ones_like(y), np.zeros_like(y)
    Rz = np.stack(
        [
            np.stack([cy, -sy, zero], -1),
            np.stack([sy, cy, zero], -1),
            np.stack([zero, zero, one], -1),
        ],
        -2,
    )
    Ry = np.stack(
        [
            np.stack([cp, zero, -sp], -1),
            np.stack([zero, one, zero], -1),
            np.stack([sp, zero, cp], -1),
        ],
        -2,
    )  # Ry(-pitch)
    Rx = np.stack(
        [
            np.stack([one, zero, zero], -1),
            np.stack([zero, cb, -sb], -1),
            np.stack([zero, sb, cb], -1),
        ],
        -2,
    )
    return Rz @ Ry @ Rx


def free_flight(n_beats=4, seed=0):
    """A free flight: the scene's wing and three body points carried by a body that pitches,
    yaws, banks and drifts. Returns scene, names, X (F, N, 3) exact, the body angles (F,) x 3
    and R (F, 3, 3)."""
    scene = WingScene(n_beats=n_beats, seed=seed, start_phase=0.3)
    names, Xw = digitized_positions(scene)
    f = scene.frames
    ph = 2 * np.pi * f / 200.0
    yaw = 25.0 + 12.0 * np.sin(ph + 0.3)
    pitch = 15.0 + 6.0 * np.sin(0.7 * ph)
    bank = -4.0 + 8.0 * np.sin(1.3 * ph + 1.0)
    R = _rot(yaw, pitch, bank)
    Xb = np.broadcast_to(np.array(list(BODY_POINTS.values())), (len(f), 3, 3))
    X = np.concatenate([Xw, Xb], 1)
    drift = np.stack([0.02 * f, -0.01 * f, 0.005 * f], -1)  # mm, a slow translation
    X = np.einsum("fij,fnj->fni", R, X) + drift[:, None]
    return scene, list(names) + list(BODY_POINTS), X, (pitch, yaw, bank), R


def _wing(scene, **extra):
    lay = digitized_layout(scene)
    d = {
        "name": "hindwing",
        "side": "right",
        "root": "root",
        "tip": "tip",
        "leading_edge": list(lay["leading_edge"]),
        "trailing_edge": list(lay["trailing_edge"]),
        "veins": [list(v) for v in lay["veins"]],
        "surface": list(lay["surface"]),
        "chordlines": "parallel-to-sagittal-plane",
        "body": {k: k for k in BODY_POINTS},
    }
    d.update(extra)
    return wing_definition_from_dict(d)


def _noisy(X, sigma_px, seed):
    """Reproject into the locust rig's 4 cameras, add ``sigma_px`` of Gaussian noise,
    triangulate again (NaN where fewer than two cameras see a point)."""
    rig = locust_rig()
    F, N, _ = X.shape
    uv = rig.project(X.reshape(-1, 3))  # (C, F N, 2)
    rng = np.random.default_rng([seed, 23])
    uv = uv + rng.normal(0, sigma_px, uv.shape)
    rec = rig.reconstruct(uv)
    return rec.X.reshape(F, N, 3)


def _true_t_hat(scene, R, frames):
    """t_hat by its definition on the exact, densely sampled tip: 0 at each maximum of
    (tip - root) . x_b (in the scene frame, which is the body frame: x), 1 at the next."""
    t = np.linspace(0, scene.n_frames - 1, 40 * scene.n_frames)
    fwd = scene.tip(t)[:, 0] - scene.hinge[0]
    k = np.flatnonzero((fwd[1:-1] > fwd[:-2]) & (fwd[1:-1] >= fwd[2:])) + 1
    starts = t[k]
    j = np.searchsorted(starts, frames, side="right") - 1
    out = np.full(len(frames), np.nan)
    ok = (j >= 0) & (j < len(starts) - 1)
    out[ok] = (frames[ok] - starts[j[ok]]) / (starts[j[ok] + 1] - starts[j[ok]])
    return out, starts


def test_body_frame_angles_are_exact():
    f = np.arange(50.0)
    pitch, yaw, bank = 10 + 30 * np.sin(f / 7), 170 * np.sin(f / 11), 60 * np.cos(f / 5)
    R = _rot(yaw, pitch, bank)
    P = {k: np.einsum("fij,j->fi", R, v) + 3.0 for k, v in BODY_POINTS.items()}
    bk = body_kinematics(P["antennae_base"], P["labrum_tip"], P["abdomen_tip"], [0, 0, 1])
    np.testing.assert_allclose(bk.pitch_deg, pitch, atol=1e-9)
    np.testing.assert_allclose(wrap_deg(bk.yaw_deg - yaw), 0, atol=1e-9)
    np.testing.assert_allclose(wrap_deg(bk.bank_deg - bank), 0, atol=1e-9)
    np.testing.assert_allclose(bk.axes, np.swapaxes(R, 1, 2), atol=1e-12)  # rows = R's columns
    # A missing point leaves that frame NaN, not the others.
    A = P["antennae_base"].copy()
    A[3] = np.nan
    ax = body_frame(A, P["labrum_tip"], P["abdomen_tip"])
    assert np.isnan(ax[3]).all() and np.isfinite(ax[[2, 4]]).all()


@pytest.mark.slow
def test_free_flight_body_and_t_hat_at_03_px():
    scene, names, X, (pitch, yaw, bank), R = free_flight()
    Xn = _noisy(X, 0.3, seed=1)
    r = analyze_points(names, Xn, _wing(scene), fps=scene.fps)
    b = r.body
    ok = b.valid
    assert ok.all()
    e = [
        np.sqrt(np.mean(wrap_deg(m - t)[ok] ** 2))
        for m, t in ((b.pitch_deg, pitch), (b.yaw_deg, yaw), (b.bank_deg, bank))
    ]
    # Tolerance 0.3 deg RMS (the issue); measured pitch 0.014, yaw 0.016, bank 0.21 deg (the
    # bank rests on the 4 mm between antennae base and labrum tip: 0.28 with 3 mm).
    assert max(e) < 0.3, e
    th, starts = _true_t_hat(scene, R, r.frames.astype(float))
    d = np.mod(r.t_hat - th + 0.5, 1.0) - 0.5
    m = np.isfinite(d)
    assert m.sum() > 100
    # Tolerance 0.01 RMS (the issue); measured 0.0005 (largest 0.0011).
    assert np.sqrt(np.mean(d[m] ** 2)) < 0.01, np.sqrt(np.mean(d[m] ** 2))
    np.testing.assert_allclose(r.timing.upstroke_starts, np.round(starts), atol=1)
    # The wing's stroke angle in the body frame is that of the tethered scene: the body's
    # motion is removed (the scene's frame is the body frame).
    _, Xw = digitized_positions(scene)  # the scene's frame is the body frame
    e_s = Xw[:, names.index("tip")] - Xw[:, names.index("root")]
    true_stroke = np.degrees(np.arctan2(e_s[:, 0], -e_s[:, 1]))
    true_dev = np.degrees(np.arcsin(e_s[:, 2] / np.linalg.norm(e_s, axis=1)))
    es = np.sqrt(np.mean((r.wing_angles["stroke_deg"] - true_stroke) ** 2))
    ed = np.sqrt(np.mean((r.wing_angles["deviation_deg"] - true_dev) ** 2))
    # Measured stroke 0.07, deviation 0.20 deg RMS (0.0007 / 0.0005 from exact points); the
    # deviation rests on z_b as the bank does: tolerance the bank's 0.3 deg + 0.1.
    assert es < 0.4 and ed < 0.4, (es, ed)


def test_t_hat_does_not_depend_on_the_vertical_with_a_body():
    scene, names, X, _, R = free_flight(n_beats=3)
    base = analyze_points(names, X, _wing(scene), fps=scene.fps, cutoff=400.0)
    tilted = analyze_points(
        names, X, _wing(scene, vertical=[0.3, -0.2, 1.0]), fps=scene.fps, cutoff=400.0
    )
    np.testing.assert_array_equal(base.timing.upstroke_starts, tilted.timing.upstroke_starts)
    np.testing.assert_allclose(base.t_hat, tilted.t_hat, atol=1e-12, equal_nan=True)
    # Exact points: t_hat within 0.005 of its definition (measured 0.0007: the parabola
    # through the three frames around each reversal).
    th, _ = _true_t_hat(scene, R, base.frames.astype(float))
    d = np.mod(base.t_hat - th + 0.5, 1.0) - 0.5
    assert np.nanmax(np.abs(d)) < 0.005, np.nanmax(np.abs(d))


def test_t_hat_from_another_wing():
    scene, names, X, _, R = free_flight(n_beats=3)
    # A "forewing" that is the hindwing shifted by a quarter beat in time, timed from the
    # hindwing's root and tip: its t_hat is the hindwing's.
    shift = int(scene.wingbeat_frames // 4)
    Xf = np.roll(X[:, : len(names) - 3], shift, axis=0)
    fore_names = [f"f_{n}" for n in names[: len(names) - 3]]
    names2 = names + fore_names
    X2 = np.concatenate([X, Xf], 1)
    lay = digitized_layout(scene)
    fw = wing_definition_from_dict(
        {
            "name": "forewing",
            "side": "right",
            "root": "f_root",
            "tip": "f_tip",
            "leading_edge": [f"f_{n}" for n in lay["leading_edge"]],
            "trailing_edge": [f"f_{n}" for n in lay["trailing_edge"]],
            "chordlines": "parallel-to-sagittal-plane",
            "body": {k: k for k in BODY_POINTS},
            "t_hat_from": {"root": "root", "tip": "tip"},
        }
    )
    hind = analyze_points(names, X, _wing(scene), fps=scene.fps, cutoff=400.0)
    fore = analyze_points(names2, X2, fw, fps=scene.fps, cutoff=400.0)
    np.testing.assert_allclose(fore.t_hat, hind.t_hat, atol=1e-9, equal_nan=True)
    alone = analyze_points(
        names2,
        X2,
        wing_definition_from_dict({**fw.to_dict(), "t_hat_from": None}),
        fps=scene.fps,
        cutoff=400.0,
    )
    assert not np.allclose(alone.t_hat, hind.t_hat, equal_nan=True)


def test_body_mapping_errors_and_outputs(tmp_path):
    scene, names, X, _, _ = free_flight(n_beats=1)
    with pytest.raises(InputError, match="'body'.*exactly the keys"):
        _wing(scene, body={"antennae_base": "a", "labrum_tip": "b"})
    with pytest.raises(InputError, match="'t_hat_from'"):
        _wing(scene, t_hat_from="hindwing")
    from wingdigitizer.analysis.export import write_body_csv, write_wing_angles_csv

    r = analyze_points(names, X, _wing(scene), fps=scene.fps, cutoff=400.0)
    rows = list(csv.reader(write_body_csv(r, tmp_path / "body.csv").read_text().splitlines()))
    assert rows[0] == ["frame", "time_s", "pitch_deg", "yaw_deg", "bank_deg"]
    assert len(rows) == 1 + scene.n_frames
    rows = list(csv.reader(write_wing_angles_csv(r, tmp_path / "w.csv").read_text().splitlines()))
    assert rows[0] == ["frame", "time_s", "wing", "stroke_deg", "deviation_deg", "pitch_deg"]
    assert rows[1][2] == "hindwing" and rows[1][3]
    import h5py

    from wingdigitizer.analysis.export import write_results_h5

    with h5py.File(write_results_h5(r, tmp_path / "r.h5"), "r") as h:  # the body group
        np.testing.assert_array_equal(h["body/pitch_deg"][()], r.body.pitch_deg)
        np.testing.assert_array_equal(h["body/wing_pitch_deg"][()], r.wing_angles["pitch_deg"])
    plain = analyze_points(names, X, _wing(scene, body=[]), fps=scene.fps, cutoff=400.0)
    assert plain.body is None
    with pytest.raises(InputError, match="body kinematics"):
        write_body_csv(plain, tmp_path / "b2.csv")
