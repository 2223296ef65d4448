"""Zero-phase Butterworth filtering, the automatic cut-off, gaps and error propagation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import optimize, signal

from wingdigitizer.analysis.filtering import (
    butterworth_coefficients,
    choose_cutoff,
    fill_short_gaps,
    filter_trajectories,
)
from wingdigitizer.errors import InputError

FPS = 974.0


@pytest.mark.parametrize("fc", [20.0, 150.0, 300.0, 450.0])
def test_two_pass_response_is_minus_3db_at_the_cutoff(fc):
    b, a = butterworth_coefficients(fc, FPS, "two-pass")

    def two_pass(f):  # forwards-backwards magnitude = |H|^2
        return abs(signal.freqz(b, a, worN=[f], fs=FPS)[1][0]) ** 2 - 1 / np.sqrt(2)

    f3 = optimize.brentq(two_pass, 1e-3, FPS / 2 - 1e-3)
    # Tolerance 1% (the issue); measured |f3/fc - 1| < 1e-9 (the correction is exact).
    assert abs(f3 / fc - 1) < 0.01
    # And in the time domain: a sinusoid at fc comes out with amplitude 1/sqrt(2).
    t = np.arange(4000) / FPS
    y = signal.filtfilt(b, a, np.sin(2 * np.pi * fc * t))
    amp = np.sqrt(2 * np.mean(y[1000:3000] ** 2))
    assert abs(amp * np.sqrt(2) - 1) < 0.01  # measured < 0.002


def test_matlab_convention_is_butter_then_filtfilt():
    # The default: MATLAB's butter(3, fc / (fs / 2)) designed at the cut-off (issue 23).
    b, a = butterworth_coefficients(150.0, FPS)
    b0, a0 = signal.butter(3, 150.0 / (FPS / 2))
    np.testing.assert_allclose(b, b0, rtol=1e-12)
    np.testing.assert_allclose(a, a0, rtol=1e-12)
    # The single pass is -3 dB at the cut-off, so the two-pass response is -6 dB there and
    # -3 dB at 132 Hz (the figure; measured 132.2 Hz).
    f3 = optimize.brentq(
        lambda f: abs(signal.freqz(b, a, worN=[f], fs=FPS)[1][0]) ** 2 - 1 / np.sqrt(2), 1.0, 150.0
    )
    assert 131.5 < f3 < 133.0, f3
    with pytest.raises(InputError, match="convention"):
        butterworth_coefficients(150.0, FPS, "butterworth")
    X = np.cumsum(np.random.default_rng(2).normal(size=(100, 1, 3)), 0)
    two = filter_trajectories(X, FPS, cutoff=100.0, convention="two-pass")
    mat = filter_trajectories(X, FPS, cutoff=100.0)
    assert mat.convention == "matlab" and two.convention == "two-pass"
    b2, a2 = butterworth_coefficients(100.0, FPS, "two-pass")
    np.testing.assert_allclose(two.X[:, 0], signal.filtfilt(b2, a2, X[:, 0], axis=0))


@pytest.mark.parametrize("noise", [0.0, 1e-3])
def test_noise_free_input_is_not_over_smoothed(noise):
    # Exact (or nearly exact) samples of a wingbeat: no residual is ever white, because
    # what the filter removes is signal. The choice must then not smooth (issue 23: the
    # knee took 3.9 deg of incidence off exact points).
    rng = np.random.default_rng([4, 1])
    sig = _wingbeat_signal(rng)
    x = sig + rng.normal(0, noise, sig.shape)
    ch = choose_cutoff([x], FPS)
    b, a = butterworth_coefficients(ch.cutoff_hz, FPS)
    err = np.sqrt(np.mean((signal.filtfilt(b, a, x) - sig)[50:-50] ** 2))
    # At least as good as leaving the samples alone plus what a 3rd-order filter at the
    # top of the grid (fps/4) takes from the 8th harmonic (~156 Hz): measured 0.0029 at no
    # noise (the 8th harmonic's amplitude is 0.05), 0.0031 at 1e-3.
    assert ch.cutoff_hz >= 200.0, ch.cutoff_hz
    assert err < 0.01, err


def test_bad_cutoff():
    with pytest.raises(InputError, match="Nyquist"):
        butterworth_coefficients(500.0, FPS)
    with pytest.raises(InputError, match="Hz or 'auto'"):
        filter_trajectories(np.zeros((50, 1, 3)), FPS, cutoff="fast")


def _wingbeat_signal(rng, n=1000, f0=19.48):
    t = np.arange(n) / FPS
    amps = [5, 2, 1, 0.6, 0.4, 0.2, 0.1, 0.05]  # 8 harmonics, up to ~156 Hz
    ph = rng.uniform(0, 2 * np.pi, 8)
    return sum(
        a * np.sin(2 * np.pi * (k + 1) * f0 * t + p)
        for k, (a, p) in enumerate(zip(amps, ph, strict=True))
    )


@pytest.mark.parametrize("noise", [0.05, 0.2, 1.0])
def test_auto_cutoff_is_within_10_percent_of_the_best_fixed(noise):
    ratios = []
    for seed in range(3):
        rng = np.random.default_rng([seed, 7])
        sig = _wingbeat_signal(rng)
        x = sig + rng.normal(0, noise, sig.shape)
        ch = choose_cutoff([x], FPS)

        def rms(fc, x=x, sig=sig):
            b, a = butterworth_coefficients(fc, FPS)
            return np.sqrt(np.mean((signal.filtfilt(b, a, x) - sig) ** 2))

        best = min(rms(f) for f in np.geomspace(20, 400, 150))
        ratios.append(rms(ch.cutoff_hz) / best)
        assert ch.white
    # Tolerance 1.10 (the issue); measured max 1.019 over 24 seeds x noise levels (0.05-1.0).
    assert max(ratios) < 1.10, ratios


def test_fill_short_gaps_only():
    x = np.sin(np.arange(60) / 5.0)
    y = x.copy()
    y[10:13] = np.nan  # short: filled
    y[30:40] = np.nan  # long: kept
    f, m = fill_short_gaps(y, max_gap=3)
    assert m[10:13].all() and not m[30:40].any() and m.sum() == 3
    # Cubic through 4 + 4 neighbours: measured 1.3e-3 (a straight line would be off ~0.03).
    assert np.abs(f[10:13] - x[10:13]).max() < 3e-3
    assert np.isnan(f[30:40]).all()


def test_runs_are_filtered_separately_and_short_runs_reported():
    rng = np.random.default_rng(3)
    n = 200
    X = np.cumsum(rng.normal(size=(n, 2, 3)), 0)
    X[80:100, 0] = np.nan  # long gap in point 0: two runs
    X[150:, 1] = np.nan
    X[140:145, 1] = np.nan  # point 1: a 5-frame run 145:150 between gaps
    res = filter_trajectories(X, FPS, cutoff=100.0, names=["a", "b"], max_gap=2)
    b, a = butterworth_coefficients(100.0, FPS)
    np.testing.assert_allclose(res.X[:80, 0], signal.filtfilt(b, a, X[:80, 0], axis=0))
    np.testing.assert_allclose(res.X[100:, 0], signal.filtfilt(b, a, X[100:, 0], axis=0))
    assert np.isnan(res.X[80:100, 0]).all() and not res.interpolated[:, 0].any()
    assert res.unfiltered[145:150, 1].all() and not res.unfiltered[:140, 1].any()
    np.testing.assert_array_equal(res.X[145:150, 1], X[145:150, 1])
    assert any("b: 1 run(s) shorter than" in w and "145:150" in w for w in res.warnings)


def test_nan_only_point_is_reported():
    X = np.full((100, 2, 3), np.nan)
    X[:, 0] = np.linspace(0, 1, 100)[:, None]
    res = filter_trajectories(X, FPS, cutoff="auto", names=["ok", "never"])
    assert any(w.startswith("never: no 3D position") for w in res.warnings)
    assert "ok" in res.choices and np.isnan(res.X[:, 1]).all()


def test_error_estimates_go_through_the_filter():
    # A constant per-frame error sigma shrinks by sqrt(sum h^2); Monte Carlo agrees.
    rng = np.random.default_rng(11)
    n, sigma, fc = 400, 0.2, 100.0
    err = np.full((n, 1), sigma)
    noise = rng.normal(0, sigma / np.sqrt(3), (300, n, 3))  # RMS 3D error sigma per frame
    res = filter_trajectories(noise[0][:, None], FPS, cutoff=fc, error_mm=err)
    b, a = butterworth_coefficients(fc, FPS)
    filt = signal.filtfilt(b, a, noise, axis=1)
    mc = np.sqrt(np.mean(np.sum(filt[:, 100:300] ** 2, -1)))
    pred = np.median(res.error_mm[100:300, 0])
    assert pred < 0.75 * sigma  # the filter does reduce the error
    # Tolerance 5%: the MC estimate from 300 x 200 samples is good to ~1%; measured ~0.5%.
    assert abs(pred / mc - 1) < 0.05


@pytest.mark.parametrize("mode", ["point", "axis", "wing"])
def test_auto_modes_label_their_choices(mode):
    rng = np.random.default_rng(5)
    sig = _wingbeat_signal(rng, n=300)
    X = np.stack([sig, 0.5 * sig, -sig], -1)[:, None, :] + rng.normal(0, 0.1, (300, 2, 3))
    res = filter_trajectories(X, FPS, cutoff="auto", mode=mode, names=["p", "q"])
    want = {
        "point": {"p", "q"},
        "axis": {f"{n}:{a}" for n in "pq" for a in "xyz"},
        "wing": {"wing"},
    }[mode]
    assert set(res.choices) == want
    assert np.isfinite(res.cutoff_hz).all() and (res.cutoff_hz > 40).all()
