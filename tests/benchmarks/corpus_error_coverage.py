"""Issue 23 on the flight corpus: body pitch/yaw/bank and t_hat accuracy, and the Monte Carlo
error bars' coverage (RMS error against the truth / RMS reported SD) of incidence, twist and
camber, on every corpus sequence at 0.3 and 1 px of click noise.

Each sequence (`wingdigitizer.synthetic.corpus`, truth only, no images) is digitized as a
user would for the analysis: the wing's root, edge, vein and feature points
(`synthetic.wing_points.digitized_layout`) and three body points (antennae base and labrum tip
on the head, 0.6 of its height above and below the body axis; the abdomen tip) clicked in every
frame where a camera sees them (truth + the noise), triangulated, then
`analyze_project(..., monte_carlo=20)`. Free-flight sequences use chords perpendicular to the
long axis (the hoverfly's), tethered ones sagittal chords (the locust's). The body frame of the
exact points equals the corpus's own body pose (checked, to 1e-14 deg). The truth of the
angles is `exact_sections` (the paper's definitions; a few frames where its root finding fails
at a fly's wing tip, |camber| > 50 %, are left out). Takes ~15-30 s per run.

Run from the worktree root:
  python tests/benchmarks/corpus_error_coverage.py [NAME ...] [--px 0.3,1] [--seed N]
      [--surface-model smooth|interpolate]
(``--seed``: the corpus flight's and the clicks' seed, default 0). The body points are where
the corpus's projects have them (`synthetic.corpus_scene.BODY_POINT_NAMES`).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from wingdigitizer.analysis.angles import wrap_deg  # noqa: E402
from wingdigitizer.analysis.body import body_kinematics  # noqa: E402
from wingdigitizer.analysis.pipeline import analyze_project  # noqa: E402
from wingdigitizer.analysis.wingdef import wing_definition_from_dict  # noqa: E402
from wingdigitizer.digitize.points import PointDef  # noqa: E402
from wingdigitizer.digitize.session import Session  # noqa: E402
from wingdigitizer.synthetic import corpus  # noqa: E402
from wingdigitizer.synthetic.wing_points import digitized_layout, exact_sections  # noqa: E402

BODY = ("antennae_base", "labrum_tip", "abdomen_tip")


def run(name: str, px: float, n_draws: int = 20, seed: int = 0, model: str = "smooth") -> dict:
    seq = corpus.render(name, images=False, seed=seed)
    scene, rig = seq.scene, seq.rig
    F = seq.n_frames
    f = np.arange(F, dtype=float)
    free = corpus.spec(name).free_flight
    chord = "perpendicular-to-long-axis" if free else "parallel-to-sagittal-plane"
    lay = digitized_layout(scene)
    names, w = list(lay["names"]), lay["wing"]
    head, b0 = scene.body[-1], scene.body[0]
    mid = np.array([head.centre[0] + 0.5 * head.semi_axes[0], 0.0, b0.centre[2]])
    up = np.array([0.0, 0.0, 0.6 * head.semi_axes[2]])
    local = np.array([mid + up, mid - up, [b0.centre[0] - b0.semi_axes[0], 0.0, b0.centre[2]]])

    def body_world(t):
        return scene.to_world(np.asarray(t, float)[:, None], local[None])

    Xw = scene.wing_surface(f[:, None], w[None, :, 0], w[None, :, 1])
    Xb = body_world(f)
    X = np.concatenate([Xw, Xb], 1)
    uv = np.stack([c.project(X) for c in rig.cameras])
    vis = np.stack(
        [c.in_image(u) & np.isfinite(u).all(-1) for c, u in zip(rig.cameras, uv, strict=True)]
    )
    rng = np.random.default_rng([seed, 77])
    s = Session.from_rig(
        rig, F, fps=float(scene.fps), points=[PointDef(n, "x") for n in names + list(BODY)]
    )
    c, fr, p = np.nonzero(vis)
    s.set_many(
        p, c, fr, uv[c, fr, p] + rng.normal(0, px, (len(c), 2)), provenance="manual", label="clicks"
    )
    s.reconstruct_all()
    wing = wing_definition_from_dict(
        {
            "name": name,
            "side": "right",
            "root": "root",
            "tip": "tip",
            "leading_edge": list(lay["leading_edge"]),
            "trailing_edge": list(lay["trailing_edge"]),
            "veins": [list(v) for v in lay["veins"]],
            "surface": list(lay["surface"]),
            "chordlines": chord,
            "body": dict(zip(BODY, BODY, strict=True)),
            "surface_model": model,
        }
    )
    r = analyze_project(s, wing, monte_carlo=n_draws, analytic_errors=False, monte_carlo_workers=1)
    out = {"name": name, "px": px, "free": free, "cutoff": r.cutoff_summary()}
    bt = body_kinematics(Xb[:, 0], Xb[:, 1], Xb[:, 2], [0, 0, 1])
    tr = seq.truth
    out["pose_check"] = max(
        np.abs(bt.pitch_deg - tr["body_pitch"]).max(),
        np.abs(wrap_deg(bt.yaw_deg - tr["body_yaw"])).max(),
        np.abs(wrap_deg(bt.bank_deg - tr["body_roll"])).max(),
    )
    ok = r.body.valid
    for k, m, t in (
        ("pitch", r.body.pitch_deg, bt.pitch_deg),
        ("yaw", r.body.yaw_deg, bt.yaw_deg),
        ("bank", r.body.bank_deg, bt.bank_deg),
    ):
        out[k] = float(np.sqrt(np.mean(wrap_deg(m - t)[ok] ** 2)))
    # t_hat by its definition on the exact tip, densely sampled
    td = np.linspace(0, F - 1, 40 * F)
    ri, ti = names.index("root"), names.index("tip")
    tip = scene.wing_surface(td, w[ti, 0], w[ti, 1])
    root = scene.wing_surface(td, w[ri, 0], w[ri, 1])
    Bd = body_world(td)
    xb = 0.5 * (Bd[:, 0] + Bd[:, 1]) - Bd[:, 2]
    xb /= np.linalg.norm(xb, axis=1, keepdims=True)
    fwd = np.sum((tip - root) * xb, 1)
    k = np.flatnonzero((fwd[1:-1] > fwd[:-2]) & (fwd[1:-1] >= fwd[2:])) + 1
    starts = td[k]
    j = np.searchsorted(starts, f, side="right") - 1
    th = np.full(F, np.nan)
    okj = (j >= 0) & (j < len(starts) - 1)
    th[okj] = (f[okj] - starts[j[okj]]) / (starts[j[okj] + 1] - starts[j[okj]])
    d = np.mod(r.t_hat - th + 0.5, 1) - 0.5
    out["t_hat"] = float(np.sqrt(np.nanmean(d**2)))
    sub = np.arange(0, F, 3)
    truth = exact_sections(scene, f[sub], r.stations, chordlines=chord, root=Xw[sub, ri])
    for kk, sk in (("incidence", "incidence_sd"), ("twist", "twist_sd"), ("camber", "camber_sd")):
        e = getattr(r, kk)[sub] - truth[kk]
        e = e if kk == "camber" else wrap_deg(e)
        sd = getattr(r.errors, sk)[sub]
        m = np.isfinite(e) & np.isfinite(sd) & (sd > 0) & (np.abs(truth["camber"]) < 50)
        out[f"{kk}_ratio"] = float(np.sqrt(np.mean(e[m] ** 2)) / np.sqrt(np.mean(sd[m] ** 2)))
        nz = r.errors.components[f"noise_{kk}"][sub][m]
        out[f"{kk}_ratio_mc"] = float(np.sqrt(np.mean(e[m] ** 2)) / np.sqrt(np.mean(nz**2)))
    return out


def main() -> None:
    if {"-h", "--help"} & set(sys.argv[1:]):
        print(__doc__)
        return
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    pxs = [0.3, 1.0]
    if "--px" in sys.argv:
        pxs = [float(x) for x in sys.argv[sys.argv.index("--px") + 1].split(",")]
        args = [a for a in args if a != sys.argv[sys.argv.index("--px") + 1]]
    seed = 0
    if "--seed" in sys.argv:
        seed = int(sys.argv[sys.argv.index("--seed") + 1])
        args = [a for a in args if a != sys.argv[sys.argv.index("--seed") + 1]]
    model = "smooth"
    if "--surface-model" in sys.argv:
        model = sys.argv[sys.argv.index("--surface-model") + 1]
        args = [a for a in args if a != model]
    print(f"uptime: {os.popen('uptime').read().strip()}; seed {seed}; surface model {model}")
    print(
        "| sequence | px | body pitch / yaw / bank RMS deg | t_hat RMS | incidence | twist | "
        "camber (ratio; Monte Carlo alone) |"
    )
    print("|---|---|---|---|---|---|---|")
    for name in args or corpus.names():
        for px in pxs:
            o = run(name, px, seed=seed, model=model)
            print(
                f"| {name}{' (free)' if o['free'] else ''} | {px:g} | {o['pitch']:.3f} / "
                f"{o['yaw']:.3f} / {o['bank']:.3f} | {o['t_hat']:.4f} | "
                f"{o['incidence_ratio']:.2f} ({o['incidence_ratio_mc']:.2f}) | "
                f"{o['twist_ratio']:.2f} ({o['twist_ratio_mc']:.2f}) | "
                f"{o['camber_ratio']:.2f} ({o['camber_ratio_mc']:.2f}) |",
                flush=True,
            )
    print(f"uptime: {os.popen('uptime').read().strip()}")


if __name__ == "__main__":
    main()
