"""The front-lit blurred-margin fit's stated uncertainty (`EdgeCandidate.edge_sigma_px`) on
corpus frames: a fit that ended where its formal error does not hold (the vein's width at its
bound, or a blurred bare-step reading of a margin with a vein) has not placed the edge, and
says so; the right views of the same image keep their finite uncertainty (issue 22, round
6)."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.tracking.edges import EdgeCandidate, as_float_image
from wingdigitizer.tracking.outline import MAX_EDGE_SIGMA_PX
from wingdigitizer.tracking.outline_silhouette import Silhouette, fit_front_lit_candidates

#: (sequence, seed, frame, camera index): each a front-lit image of the corpus (the test
#: seeds), with the chosen candidates of the benchmark's clicks there, as the matcher hands
#: them to the fit (`bench_outline_corpus.py --every 20`; xy, normal into the wing, tangent
#: of the epipolar curve) and whether the fit reads them right (within 0.5 px of the drawn
#: outline). Found by dumping every chosen front-lit view of forewing_patches and le_veins
#: seeds 0-14; the wrong ones were unflagged before (stated +-0.18 and +-0.20 px).
CASES = {
    ("forewing_patches", 2, 80, 3): [
        # the vein's width runs to the fit's 8 px bound: read 0.96 px inside
        ((579.06, 276.57), (0.7873, 0.6165), (0.5805, 0.8142), False),
        ((580.29, 330.32), (-0.8813, -0.4726), (0.5721, 0.8202), True),
        ((602.08, 285.41), (-0.8776, -0.4793), (0.5844, 0.8115), True),
        ((623.27, 241.47), (-0.8949, -0.4463), (0.5964, 0.8027), True),
        ((642.44, 176.74), (0.8424, 0.5388), (0.6117, 0.7911), True),
        ((609.66, 228.80), (0.8352, 0.5499), (0.5955, 0.8034), True),
        ((551.09, 318.02), (0.8294, 0.5586), (0.5673, 0.8235), True),
    ],
    ("le_veins", 2, 120, 3): [
        # a bare step under a 1.3 px blur, where the margin has a vein: 1.21 px off
        ((652.12, 438.81), (0.2493, -0.9684), (0.5712, 0.8208), False),
        ((589.25, 351.06), (-0.3718, 0.9283), (0.5708, 0.8211), True),
        ((630.93, 365.37), (-0.3759, 0.9267), (0.5780, 0.8160), True),
        ((715.31, 395.63), (-0.4293, 0.9032), (0.5917, 0.8062), True),
        ((707.00, 448.18), (0.0996, -0.9950), (0.5817, 0.8134), True),
        ((598.34, 421.71), (0.3324, -0.9431), (0.5618, 0.8273), True),
        ((552.80, 405.54), (0.4099, -0.9121), (0.5538, 0.8327), True),
    ],
}


def _distance_to(poly: np.ndarray, xy: np.ndarray) -> float:
    """Distance px from ``xy`` to the polyline ``poly`` (n, 2)."""
    a, b = poly[:-1], poly[1:]
    d = b - a
    s = np.clip(np.einsum("ij,ij->i", xy - a, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + s[:, None] * d - xy, axis=1)))


@pytest.mark.slow
@pytest.mark.parametrize("key", list(CASES), ids=lambda k: f"{k[0]}-{k[1]}")
def test_a_front_lit_fit_that_has_not_placed_the_edge_says_so(key):
    from wingdigitizer.synthetic import corpus
    from wingdigitizer.synthetic.corpus_scene import FlightRenderer

    name, seed, frame, cam = key
    seq = corpus.render(name, seed=seed, scale=1.0, images=False)
    r = FlightRenderer(seq.scene, seq.rig, seq.style, seed=seed)
    img = as_float_image(r.render(frame, cam))
    outline = seq.rig[cam].project(r.frame_geometry(frame)["outline"])
    sil = Silhouette(img, np.full(img.shape, 38.0, np.float32))  # the corpus's background
    cands = [
        EdgeCandidate(
            np.array(xy),
            0.0,
            50.0,
            60.0,
            0.3,
            "step",
            normal=np.array(n),
            tangent=np.array(t),
        )  # fmt: skip
        for xy, n, t, _ in CASES[key]
    ]
    fits = fit_front_lit_candidates([img] * len(cands), [sil] * len(cands), cands)
    for (_, _, _, right), f in zip(CASES[key], fits, strict=True):
        err = _distance_to(outline, f.xy)
        if right:
            # Measured: 0.00-0.40 px off, stated +-0.05-0.33 px, no note.
            assert err < 0.5 and f.edge_sigma_px < MAX_EDGE_SIGMA_PX and not f.edge_note, (
                err,
                f.edge_sigma_px,
            )
        else:
            # Measured: 0.96 / 1.21 px off; stated +-0.18 / +-0.20 px before (unflagged).
            assert err > 0.5  # the case is still one the fit misreads
            assert f.edge_sigma_px == np.inf
            assert "ran to its 8 px bound" in f.edge_note or "found no vein" in f.edge_note


def test_the_flag_says_why_the_fit_has_not_placed_the_edge():
    """A view whose candidate's fit has not placed the edge (`edge_sigma_px` inf) is flagged
    with the fit's reason (`EdgeCandidate.edge_note`) and left out of the 3D point; without a
    reason the flag says the fit found no edge, as before."""
    from wingdigitizer.synthetic.rigs import locust_rig
    from wingdigitizer.tracking.outline import OutlineMatch, OutlineMatcher, ViewMatch

    rig = locust_rig()
    X = np.array([2.0, 1.0, 0.5])
    uv = rig.project(X[None])[:, 0]
    note = "the blurred-margin fit's vein ran to its 8 px bound"
    views = [ViewMatch(0, uv[0], np.nan, "")]
    for k, (sg, why) in enumerate([(0.1, ""), (np.inf, note), (np.inf, "")], start=1):
        c = EdgeCandidate(uv[k], 0.0, 20.0, 60.0, 0.2, "step", edge_sigma_px=sg, edge_note=why)
        views.append(ViewMatch(k, uv[k], 60.0, "", (c,), 0, np.empty((0, 2)), 0.2))
    out = OutlineMatcher(rig)._finish(
        OutlineMatch(0, uv[0], tuple(views), np.full(3, np.nan), np.nan, ())
    )
    assert out.views[2].flag.startswith(f"edge position uncertain ({note}")
    assert "found no edge" in out.views[3].flag
    assert not out.views[1].flag and out.used == (0, 1)
