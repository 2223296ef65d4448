"""The camber's second extreme and the Monte Carlo's selection term (issue 23)."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer._resources import resource_path
from wingdigitizer.analysis.angles import camber_runner_up, station_angles
from wingdigitizer.analysis.batch import BatchAngles
from wingdigitizer.analysis.montecarlo import selection_error
from wingdigitizer.analysis.pipeline import analyze_points
from wingdigitizer.analysis.wingdef import load_wing_definition
from wingdigitizer.synthetic.wing import WingScene
from wingdigitizer.synthetic.wing_points import digitized_positions

XI = np.linspace(0.0, 1.0, 201)


def test_runner_up_is_the_other_lobe():
    # two lobes of opposite sign: xi (1 - xi)(1 - 2.2 xi) changes sign at xi = 1/2.2
    two = XI * (1 - XI) * (1 - 2.2 * XI)
    one = XI * (1 - XI)  # one lobe: no second extreme
    same = np.sin(2 * np.pi * XI) ** 2 * (1 + 0.3 * XI)  # two lobes of one sign
    j = camber_runner_up(np.stack([two, one, same, -two]))
    a = np.abs(two)
    first = np.argmax(a)
    other = np.flatnonzero(np.sign(two) != np.sign(two[first]))
    assert j[0] == other[np.argmax(a[other])] and two[j[0]] * two[first] < 0
    assert j[1] == -1
    assert j[2] == np.argmax(np.where(XI < 0.5, same, 0)) and same[j[2]] < same.max()
    assert j[3] == j[0]


@pytest.mark.parametrize(
    "t1, t2, s, mc_lo, mc_hi",
    [
        # two near-equal lobes against the noise: the data pick the wrong one often, and a
        # Monte Carlo read at the data's extreme under-reads by 4-11 (measured 4.66 and
        # 11.3); with the selection term the ratio is 1.10 and 0.81 (4,000 trials)
        (2.6, -2.0, 0.5, 3.0, np.inf),
        (1.0, -0.9, 0.05, 3.0, np.inf),
        # a second lobe far below the first: no wrong picks, no term (ratio 1.00)
        (3.0, -0.5, 0.2, 0.9, 1.1),
        # a flat section, both lobes noise: 1.31 alone, 1.30 with the term (mostly no term:
        # the second lobe is within 2 SD of zero; 1.16 without that gate)
        (0.1, -0.05, 0.5, 1.1, 1.5),
    ],
)
def test_selection_term_covers_a_wrong_pick(t1, t2, s, mc_lo, mc_hi):
    rng = np.random.default_rng(23)
    n = 4000  # the ratio's own sampling error ~ 1 / sqrt(2 n) = 1 %
    a, b = t1 + rng.normal(0, s, n), t2 + rng.normal(0, s, n)
    pick = np.abs(a) >= np.abs(b)
    c1, c2 = np.where(pick, a, b), np.where(pick, b, a)
    err = c1 - (t1 if abs(t1) >= abs(t2) else t2)
    # the draws' SDs of |c1| - |c2| and of c1 - c2, both read at fixed places: independent
    # lobes of SD s each
    g = np.full(n, np.sqrt(2) * s)
    sel = selection_error(c1, c2, g, g, np.full(n, s))
    assert mc_lo <= np.sqrt(np.mean(err**2)) / s <= mc_hi  # the Monte Carlo alone
    ratio = np.sqrt(np.mean(err**2) / np.mean(s**2 + sel**2))
    assert 0.75 <= ratio <= 1.33
    if abs(abs(t1) - abs(t2)) > 5 * s:  # the term is negligible (measured RMS 8e-4 s)
        assert np.sqrt(np.mean(sel**2)) < 0.01 * s


def test_selection_error_without_draws_or_lobe():
    c1 = np.array([2.0, 2.0, 2.0])
    c2 = np.array([np.nan, -1.9, -1.9])
    assert (selection_error(c1, c2, None) == 0).all()
    out = selection_error(c1, c2, np.array([0.1, 0.0, 0.1]))
    # no second lobe -> 0; a gap SD of 0 with |c1| > |c2| -> never flipped -> 0;
    # z = 1: sqrt(Phi(-1)) * 3.9 = 0.4097 * 3.9
    np.testing.assert_allclose(out, [0.0, 0.0, np.sqrt(0.158655) * 3.9], rtol=1e-5)
    # the draws' share of c1 - c2 comes off: sqrt(Phi(-1) (3.9^2 - 1.5^2)); all of it -> 0
    out = selection_error(c1, c2, np.full(3, 0.1), np.array([1.5, 1.5, 4.0]))
    np.testing.assert_allclose(out[1:], [np.sqrt(0.158655 * (3.9**2 - 1.5**2)), 0.0], rtol=1e-5)
    # a second lobe within 2 SD of zero is noise: no term (1.9 against 2 x 1.0); beyond, kept
    out = selection_error(c1, c2, np.full(3, 0.1), None, np.array([1.0, 1.0, 0.9]))
    np.testing.assert_allclose(out, [0.0, 0.0, np.sqrt(0.158655) * 3.9], rtol=1e-5)


def test_batch_second_extreme_equals_per_frame():
    scene = WingScene(n_frames=30, start_phase=0.68)
    names, Xt = digitized_positions(scene)
    X = Xt + np.random.default_rng(14).normal(0, 0.2, Xt.shape)  # noise makes second lobes
    wing = load_wing_definition(resource_path("wings", "locust_hindwing.json"))
    r = analyze_points(list(names), X, wing, fps=scene.fps, cutoff=150.0, max_gap=0)
    sag = np.broadcast_to(wing.sagittal_normal, (len(X), 3))
    ba = BatchAngles(wing, r.point_names, r.vertical)
    b = ba(r.filtered.X, sag)
    n_alt = 0
    for f in range(len(X)):
        a = station_angles(r.surfaces[f], wing.stations, r.vertical, wing.incidence)
        np.testing.assert_array_equal(a["camber_alt_xi_index"], b["camber_alt_xi_index"][f])
        # rounding only (as the camber: measured <= 5e-9 pp)
        np.testing.assert_allclose(b["camber_alt"][f], a["camber_alt"], rtol=0, atol=1e-6)
        n_alt += int(np.isfinite(a["camber_alt"]).sum())
    assert n_alt > 20  # measured 32 of 270 sections
    # read at given places: the draws' reading of the data's second extreme
    ba.camber_alt_at = np.where(b["camber_alt_xi_index"] >= 0, 100, -1)
    at = ba(r.filtered.X, sag)
    for f in range(len(X)):
        e = r.surfaces[f].eta(np.asarray(wing.stations)[:, None], XI[None, :])
        want = np.where(b["camber_alt_xi_index"][f] >= 0, 100.0 * e[:, 100], np.nan)
        want[~np.isfinite(b["camber"][f])] = np.nan
        np.testing.assert_allclose(at["camber_alt"][f], want, rtol=0, atol=1e-6)
