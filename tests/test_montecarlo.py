"""Monte Carlo error analysis (seed section 3.2.3, issue 14): regression of 3D error on RPE,
and the spread of a derived angle over noisy draws against the actual error from truth."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from wingdigitizer.analysis.montecarlo import (
    monte_carlo,
    monte_carlo_draws,
    monte_carlo_result,
    noisy_reconstructions,
    rpe_error_regression,
)
from wingdigitizer.errors import Cancelled, InputError
from wingdigitizer.synthetic import locust_rig
from wingdigitizer.synthetic.demo import demo_scene

RIG = locust_rig()
FRAMES = np.arange(0, 150, 3)
TRUTH = demo_scene().truth(FRAMES).markers  # (50 frames, markers, 3) mm


def test_regression_slope_is_what_the_analytic_covariance_implies():
    reg = rpe_error_regression(RIG, TRUTH, draws_per_level=2, seed=3)
    # mean error grows linearly with mean RPE (measured r2 = 0.99997)
    assert reg.r2 > 0.999
    # the issue: the slope the analytic covariance implies, within 10 % (measured: 0.1143 vs
    # 0.1138 mm/px, 0.5 % apart)
    assert reg.slope_mm_per_px == pytest.approx(reg.analytic_slope_mm_per_px, rel=0.10)
    # mean RPE tracks the added noise (4 cameras keep 5 of 8 dof; measured ratio 0.98-1.00)
    ratio = reg.mean_rpe_px / reg.sigma_px
    assert np.all((ratio > 0.8) & (ratio < 1.2))
    # sigma_for_rpe inverts it
    assert reg.sigma_for_rpe(reg.mean_rpe_px[2]) == pytest.approx(reg.sigma_px[2], rel=1e-6)
    assert reg.error_mm(1.0) == pytest.approx(reg.slope_mm_per_px)


def test_fewer_cameras_give_a_steeper_slope():
    seen = np.ones((4, *TRUTH.shape[:2]), bool)
    seen[2:] = False  # cam1 and cam2 only
    two = rpe_error_regression(RIG, TRUTH, seen, seed=1)
    four = rpe_error_regression(RIG, TRUTH, seed=1)
    assert two.slope_mm_per_px > 1.5 * four.slope_mm_per_px
    # measured: 0.658 vs 0.656 mm/px analytic (four cameras: 0.114)
    assert two.slope_mm_per_px == pytest.approx(two.analytic_slope_mm_per_px, rel=0.10)


def chord_angle(X: np.ndarray, a: int = 0, b: int = 5) -> dict:
    """Elevation (deg) of the line from marker a to marker b in every frame."""
    d = X[:, b] - X[:, a]
    return {"angle": np.degrees(np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])))}


def test_monte_carlo_sd_predicts_the_actual_error_within_25_percent():
    noise = 0.3  # px, known: the truth's projections plus this noise are the "data"
    truth = demo_scene().truth(np.arange(150)).markers  # every frame: 150 error samples
    rng = np.random.default_rng(14)
    uv = RIG.project(truth) + rng.normal(0, noise, (4, *truth.shape[:2], 2))
    X_data, _ = RIG.triangulate(uv.reshape(4, -1, 2))
    X_data = X_data.reshape(truth.shape)
    actual = chord_angle(X_data)["angle"] - chord_angle(truth)["angle"]
    mc = monte_carlo(chord_angle, RIG, X_data, None, noise, n_draws=100, seed=5, workers=1)
    predicted = np.sqrt(np.mean(mc.sd["angle"] ** 2))
    observed = np.sqrt(np.mean(actual**2))
    # The observed RMS of 150 errors is itself uncertain by about 1/sqrt(300) = 6 %.
    # measured: predicted 0.140 deg, observed 0.137-0.147 deg over four noise seeds
    assert predicted == pytest.approx(observed, rel=0.25)


def test_draws_are_the_same_in_one_process_and_in_two():
    f = functools.partial(chord_angle, a=1, b=7)
    X = TRUTH[:10]
    one = monte_carlo(f, RIG, X, None, 0.5, n_draws=12, seed=9, workers=1)
    two = monte_carlo(f, RIG, X, None, 0.5, n_draws=12, seed=9, workers=2)
    np.testing.assert_allclose(one.sd["angle"], two.sd["angle"], rtol=1e-9)
    np.testing.assert_allclose(one.mean["angle"], two.mean["angle"], rtol=1e-9)
    other = monte_carlo(f, RIG, X, None, 0.5, n_draws=12, seed=10, workers=1)
    assert not np.allclose(one.sd["angle"], other.sd["angle"])


def test_the_result_is_the_same_to_the_last_bit_however_the_draws_are_split():
    """The draws' outputs are added in draw order whoever ran them: one process, a pool of
    two (its chunks ending in any order), or pieces run apart (`monte_carlo_draws`, as the
    batch's workers do) and added up by `monte_carlo_result`."""
    f = functools.partial(chord_angle, a=1, b=7)
    X = TRUTH[:10]
    one = monte_carlo(f, RIG, X, None, 0.5, n_draws=12, seed=9, workers=1)
    two = monte_carlo(f, RIG, X, None, 0.5, n_draws=12, seed=9, workers=2)
    pieces = [(0, 5), (5, 1), (6, 6)]  # another chunking than either of the above
    outs = [monte_carlo_draws(f, RIG, X, None, 0.5, a, n, seed=9) for a, n in pieces]
    apart = monte_carlo_result([o for out in outs for o in out], sigma_px=0.5, seed=9)
    for other in (two, apart):
        assert other.n_draws == 12
        for key in ("mean", "sd"):
            a, b = getattr(one, key)["angle"], getattr(other, key)["angle"]
            assert a.tobytes() == b.tobytes(), key  # bit for bit
    # the same sums in another order differ in the last bits (so the test can fail):
    # measured on this data: 9 of 10 SDs differ, by up to 2.1e-12 deg (5.5e-12 relative)
    shuffled = monte_carlo_result([o for out in outs[::-1] for o in out], sigma_px=0.5, seed=9)
    assert shuffled.sd["angle"].tobytes() != one.sd["angle"].tobytes()
    np.testing.assert_allclose(shuffled.sd["angle"], one.sd["angle"], rtol=1e-10)
    with pytest.raises(InputError, match="at least 2 draws"):
        monte_carlo_result(outs[1], sigma_px=0.5)


def test_noisy_reconstructions_are_seeded_per_draw():
    a = list(noisy_reconstructions(RIG, TRUTH[:2], None, 0.5, 3, seed=1))
    b = list(noisy_reconstructions(RIG, TRUTH[:2], None, 0.5, 2, seed=1, start=1))
    np.testing.assert_array_equal(a[1], b[0])
    np.testing.assert_array_equal(a[2], b[1])


def test_cancel_and_bad_input():
    with pytest.raises(Cancelled):
        monte_carlo(chord_angle, RIG, TRUTH, None, 0.3, n_draws=10, workers=1, cancel=lambda: True)
    with pytest.raises(InputError, match="at least 2 draws"):
        monte_carlo(chord_angle, RIG, TRUTH, None, 0.3, n_draws=0)
    with pytest.raises(InputError, match="positive number of px"):
        monte_carlo(chord_angle, RIG, TRUTH, None, -1.0, n_draws=5)
    with pytest.raises(InputError, match="two positive noise levels"):
        rpe_error_regression(RIG, TRUTH, sigmas_px=[0.5])
    with pytest.raises(InputError, match="no point is seen"):
        rpe_error_regression(RIG, np.full((3, 3), np.nan))
