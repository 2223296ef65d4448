"""Zero-phase low-pass filtering of 3D point trajectories, with an automatic cut-off.

The paper's filter (Walker et al. 2009, section 2.7): a third-order low-pass
Butterworth run forwards and backwards (zero phase). By default (``convention=
"matlab"``, issue 23) the single pass is designed at the cut-off, as MATLAB's
``butter(3, fc / (fs / 2))`` then ``filtfilt`` (the usual way to do what the paper
describes): running it twice squares the magnitude response, so the zero-phase
filter is -6 dB at ``fc`` (-3 dB at 132 Hz for ``fc`` = 150 Hz at 974 fps). With
``convention="two-pass"`` `butterworth_coefficients` corrects the design
frequency so that the *two-pass* response is -3 dB at the requested cut-off (the
usual correction, Winter 2009 "Biomechanics and motor control of human movement"
3.4.4.3, done exactly in the bilinear transform's warped frequency).

Automatic cut-off (`choose_cutoff`): the paper picks "the lowest cut-off
frequency at which the autocorrelation function [of the residual] had the
properties of white noise" (after Challis 1999, J. Appl. Biomech. 15, 303).
A low-pass filter never leaves an exactly white residual, even of pure white
noise: the residual of white noise is white noise minus its low band, whose
autocorrelation is known from the filter alone. So the test here compares the
residual's autocorrelation at lags 1..M with the autocorrelation that white
noise alone would leave through the same filter, by a Ljung-Box-like statistic
``Q = N sum_k (rho_k - rho_white_k)^2 / b_k`` (``N`` the samples of one series, ``b_k``
Bartlett's variance factor of a sample autocorrelation of that residual; the filter's
start-up transients at both ends of a run are left out); the chosen cut-off is the
lowest one on a log grid at which ``Q`` is below its 95 % point (chi-squared with M
degrees of freedom), i.e. the residual is indistinguishable from filtered-out white
noise -- or, since ``Q`` wanders about its plateau once all the signal passes, within
`KNEE_FACTOR` of the smallest ``Q`` on the grid (so that a chance excursion at the right
cut-off does not push the choice far up). If no cut-off's residual is white, there
is no noise the test can find (noise-free or nearly noise-free data, or noise coloured
like the signal): the highest cut-off on the grid is taken, so that the signal is never
smoothed away, and the report says so.

Gaps (NaN samples): each contiguous run is filtered on its own; a gap of at
most ``max_gap`` frames between two runs is first filled by cubic
interpolation (and marked in `FilterResult.interpolated`); a longer gap is
never bridged. Runs shorter than ``min_run`` frames cannot be filtered
(filtfilt's edge padding needs more samples): they are kept unfiltered,
marked in `FilterResult.unfiltered`, and listed in the warnings.

Errors: per-sample RMS 3D error estimates (``error_mm``) are propagated
through the same filter, assuming frame-to-frame independent errors (the
paper's argument for frequency-based filtering): the variance of a filtered
sample is ``sum_k h_k^2 var_{t-k}``, ``h`` the impulse response of the
forwards-backwards filter at the chosen cut-off.

This module works on arrays only; it knows nothing about wings or projects.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy import signal
from scipy.interpolate import CubicSpline
from scipy.stats import chi2

from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)

__all__ = [
    "CONVENTIONS",
    "ORDER",
    "butterworth_coefficients",
    "filtfilt_runs",
    "runs",
    "fill_short_gaps",
    "white_residual_autocorrelation",
    "residual_autocorrelation",
    "CutoffChoice",
    "choose_cutoff",
    "FilterResult",
    "filter_trajectories",
]

ORDER = 3
#: Lags of the residual autocorrelation examined by the automatic cut-off.
DEFAULT_LAGS = 20
#: Fraction of lags allowed outside the 95 % white-noise band.
WHITE_FRACTION = 0.05
#: A cut-off is accepted when its Q is below the 95 % point or within this factor of the
#: smallest Q on the grid (see `choose_cutoff`).
KNEE_FACTOR = 1.5
_PADLEN = 3 * (ORDER + 1)  # scipy.signal.filtfilt's default edge padding for order 3


def _correction(n_passes: int = 2, order: int = ORDER) -> float:
    # |H|^(2 n_passes) = 1/2 at fc  <=>  (w/wc)^(2 order) = 2^(1/n_passes) - 1
    return (2.0 ** (1.0 / n_passes) - 1.0) ** (1.0 / (2 * order))


#: How a cut-off is turned into a filter: ``"matlab"`` (the default, issue 23) designs the
#: single pass at the cut-off, as MATLAB's ``butter(3, fc / (fs / 2))`` then ``filtfilt`` do
#: (the two-pass response is then -6 dB at ``fc``); ``"two-pass"`` corrects the design so that
#: the forwards-backwards response is -3 dB at ``fc``.
CONVENTIONS = ("matlab", "two-pass")


def _check_convention(convention: str) -> str:
    if convention not in CONVENTIONS:
        raise InputError(f"unknown cut-off convention {convention!r} (matlab or two-pass)")
    return convention


def butterworth_coefficients(
    cutoff_hz: float, fps: float, convention: str = "matlab"
) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients (b, a) of the single-pass 3rd-order Butterworth for a cut-off.

    Parameters
    ----------
    cutoff_hz : float
        The cut-off, Hz; ``0 < cutoff_hz < fps / 2``.
    fps : float
        Sampling rate, frames/s.
    convention : {"matlab", "two-pass"}
        ``"matlab"``: the single pass is -3 dB at ``cutoff_hz`` (``butter(3, fc / (fs / 2))``);
        ``"two-pass"``: the forwards-backwards response is -3 dB (half power) at ``cutoff_hz``.

    Designs are cached (an automatic cut-off tries the same grid for every point).

    Examples
    --------
    >>> b, a = butterworth_coefficients(150.0, 974.0, "two-pass")
    >>> from scipy.signal import freqz
    >>> round(float(abs(freqz(b, a, worN=[150.0], fs=974.0)[1][0]) ** 2), 4)
    0.7071
    """
    b, a = _butter(float(cutoff_hz), float(fps), _check_convention(convention))
    return b.copy(), a.copy()


@functools.lru_cache(maxsize=4096)
def _butter(fc: float, fps: float, convention: str) -> tuple[np.ndarray, np.ndarray]:
    if not (fps > 0 and 0 < fc < fps / 2):
        raise InputError(
            f"filter cut-off {fc:g} Hz must lie between 0 and the Nyquist "
            f"frequency ({fps / 2:g} Hz at {fps:g} frames/s)"
        )
    if convention == "two-pass":
        warped = np.tan(np.pi * fc / fps) / _correction()
        design = fps / np.pi * np.arctan(warped)
    else:
        design = fc
    b, a = signal.butter(ORDER, 2.0 * design / fps)
    b.setflags(write=False)
    a.setflags(write=False)
    return b, a


def runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """Contiguous runs of True in a 1D bool array, as ``[(start, stop), ...]`` (stop exclusive)."""
    v = np.concatenate([[False], np.asarray(valid, bool), [False]])
    d = np.diff(v.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def fill_short_gaps(x: np.ndarray, max_gap: int) -> tuple[np.ndarray, np.ndarray]:
    """Fill interior NaN gaps of at most ``max_gap`` samples by cubic interpolation.

    Parameters
    ----------
    x : ndarray of shape (n,)
    max_gap : int
        Longest gap (in samples) that is filled; 0 fills nothing.

    Returns
    -------
    filled : ndarray (n,)
    interpolated : ndarray (n,) of bool
        True where a value was filled in.
    """
    x = np.array(x, dtype=float)
    interp = np.zeros(x.shape, bool)
    valid = np.isfinite(x)
    if max_gap <= 0 or valid.sum() < 2:
        return x, interp
    r = runs(valid)
    idx = np.flatnonzero(valid)
    for (_, stop), (start, _) in zip(r[:-1], r[1:], strict=True):
        if start - stop > max_gap:
            continue
        # Up to 4 known samples on each side of the gap carry the cubic.
        left = idx[idx < stop][-4:]
        right = idx[idx >= start][:4]
        knots = np.concatenate([left, right])
        if len(knots) >= 4:
            x[stop:start] = CubicSpline(knots, x[knots])(np.arange(stop, start))
        else:
            x[stop:start] = np.interp(np.arange(stop, start), knots, x[knots])
        interp[stop:start] = True
    return x, interp


def filtfilt_runs(
    x: np.ndarray, b: np.ndarray, a: np.ndarray, min_run: int
) -> tuple[np.ndarray, np.ndarray]:
    """Forwards-backwards filter each contiguous finite run of ``x`` (n,) separately.

    Returns ``(y, unfiltered)``: runs shorter than ``min_run`` are copied unfiltered and
    flagged True in ``unfiltered``; NaN stays NaN.
    """
    y = np.full(x.shape, np.nan)
    unf = np.zeros(x.shape, bool)
    for s, e in runs(np.isfinite(x)):
        if e - s < max(min_run, _PADLEN + 1):
            y[s:e] = x[s:e]
            unf[s:e] = True
        else:
            y[s:e] = signal.filtfilt(b, a, x[s:e])
    return y, unf


def _impulse_response(b: np.ndarray, a: np.ndarray, n: int = 401) -> np.ndarray:
    d = np.zeros(2 * n + 1)
    d[n] = 1.0
    h = signal.filtfilt(b, a, d)
    keep = np.abs(h) > 1e-9 * np.abs(h).max()
    k = int(np.max(np.abs(np.flatnonzero(keep) - n)))
    return h[n - k : n + k + 1]


@functools.lru_cache(maxsize=4096)
def _white_ac(cutoff_hz: float, fps: float, lags: int, convention: str = "matlab") -> np.ndarray:
    b, a = _butter(cutoff_hz, fps, convention)
    h = _impulse_response(b, a)
    g = -h
    g[len(h) // 2] += 1.0
    c = np.correlate(g, g, "full")[len(g) - 1 :]
    out = np.zeros(lags)
    m = min(lags, len(c) - 1)
    out[:m] = c[1 : m + 1] / c[0]
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=4096)
def _bartlett(cutoff_hz: float, fps: float, lags: int, convention: str = "matlab") -> np.ndarray:
    """N x variance of the sample autocorrelation at lags 1..lags of white noise's residual
    (Bartlett's formula with the residual's own autocorrelation)."""
    J = lags + 200
    r = np.concatenate([[1.0], _white_ac(cutoff_hz, fps, 2 * J, convention)])  # rho_0 .. rho_2J

    def rho(i):
        return r[np.minimum(np.abs(i), 2 * J)]

    j = np.arange(-J, J + 1)
    out = np.empty(lags)
    for k in range(1, lags + 1):
        rk = rho(k)
        out[k - 1] = np.sum(
            rho(j) ** 2
            + rho(j + k) * rho(j - k)
            - 4 * rk * rho(j) * rho(j - k)
            + 2 * rho(j) ** 2 * rk**2
        )
    out.setflags(write=False)
    return out


def white_residual_autocorrelation(
    cutoff_hz: float, fps: float, lags: int = DEFAULT_LAGS, convention: str = "matlab"
) -> np.ndarray:
    """Autocorrelation at lags 1..``lags`` of what white noise leaves as residual (raw minus
    filtered) through the zero-phase filter at ``cutoff_hz``, (lags,)."""
    return _white_ac(float(cutoff_hz), float(fps), int(lags), _check_convention(convention)).copy()


def residual_autocorrelation(
    residuals: list[np.ndarray], lags: int = DEFAULT_LAGS
) -> tuple[np.ndarray, int]:
    """Pooled autocorrelation at lags 1..``lags`` of several residual runs (each 1D, finite).

    Each run's mean is removed; products and squares are summed over runs. Returns
    ``(rho (lags,), n_samples)``.
    """
    num = np.zeros(lags)
    den = 0.0
    n = 0
    for r in residuals:
        r = r - r.mean()
        den += float(r @ r)
        n += len(r)
        for k in range(1, min(lags, len(r) - 1) + 1):
            num[k - 1] += float(r[:-k] @ r[k:])
    return (num / den if den > 0 else np.zeros(lags)), n


def _stacked_autocorrelation(stacks: list[np.ndarray], lags: int) -> np.ndarray:
    """`residual_autocorrelation` of the rows of 2D arrays (runs of equal length stacked),
    vectorized over the rows."""
    num = np.zeros(lags)
    den = 0.0
    for r in stacks:
        r = r - r.mean(1, keepdims=True)
        den += float(np.sum(r * r))
        for k in range(1, min(lags, r.shape[1] - 1) + 1):
            num[k - 1] += float(np.sum(r[:, :-k] * r[:, k:]))
    return num / den if den > 0 else np.zeros(lags)


@dataclass(frozen=True)
class CutoffChoice:
    """The automatic cut-off of one group of series (a point axis, a point, or the wing).

    Attributes
    ----------
    cutoff_hz : float
        The chosen -3 dB cut-off of the zero-phase filter.
    white : bool
        True if some cut-off on the grid left a residual that passed the whiteness test
        (``Q`` below its 95 % point); False if none did (the highest grid cut-off was taken).
    fraction_outside : float
        Fraction of lags outside the 95 % band at ``cutoff_hz``.
    grid_hz : ndarray (G,)
        The cut-offs tried.
    statistic : ndarray (G,)
        Sum over lags of the squared difference between the residual's autocorrelation and
        white noise's, per grid cut-off.
    autocorrelation : ndarray (lags,)
        The residual's autocorrelation at ``cutoff_hz`` (lags 1..M).
    white_autocorrelation : ndarray (lags,)
        What white noise alone would leave at ``cutoff_hz``.
    band : float
        ``1.96 / sqrt(N)``, ``N`` the samples per series.
    n_samples : int
        Samples pooled (all series).
    q, q_critical : float
        Ljung-Box-like ``Q = N sum_k (rho_k - rho_white_k)^2 / b_k`` at ``cutoff_hz`` and its 95 %
        point (chi-squared with one degree of freedom per lag).
    """

    cutoff_hz: float
    white: bool
    fraction_outside: float
    grid_hz: np.ndarray
    statistic: np.ndarray
    autocorrelation: np.ndarray
    white_autocorrelation: np.ndarray
    band: float
    n_samples: int
    q: float = float("nan")
    q_critical: float = float("nan")


def default_grid(fps: float, n: int = 48) -> np.ndarray:
    """Log-spaced cut-offs from ``fps/200`` to ``fps/4`` (Hz).

    Above a quarter of the frame rate the residual is a sliver of the noise near Nyquist
    whose autocorrelation says little (and the paper's point is to filter two or three times
    below Nyquist)."""
    return np.geomspace(fps / 200.0, fps / 4.0, n)


def choose_cutoff(
    series: list[np.ndarray],
    fps: float,
    *,
    grid: np.ndarray | None = None,
    lags: int = DEFAULT_LAGS,
    min_run: int = 2 * _PADLEN,
    convention: str = "matlab",
) -> CutoffChoice:
    """The lowest cut-off whose residual is indistinguishable from white noise's.

    Parameters
    ----------
    series : list of ndarray (n,)
        One or more sampled signals (NaN where missing; short gaps should already be
        filled) pooled into one choice, e.g. the x, y, z of one point.
    fps : float
        Frames per second.
    grid : ndarray, optional
        Cut-offs to try (Hz, ascending); default `default_grid`.
    convention : {"matlab", "two-pass"}
        How a cut-off becomes a filter (`butterworth_coefficients`).

    Noise-free data: if no cut-off leaves a white residual, what every cut-off removes is
    (mostly) signal: the noise is too small to be found below ``fps/4``, and the highest
    cut-off on the grid is taken, never the knee (which over-smoothed exact points by 3.9 deg
    of incidence, issue 23). Coloured noise is then left in, never the signal taken out.

    Raises
    ------
    InputError
        If no run is long enough (``min_run`` samples) to judge.
    """
    grid = default_grid(fps) if grid is None else np.sort(np.asarray(grid, float))
    pieces = [x[s:e] for x in series for s, e in runs(np.isfinite(x)) if e - s >= min_run]
    if not pieces:
        raise InputError(
            f"no run of at least {min_run} consecutive frames to choose a cut-off from"
        )
    n_total = sum(len(p) for p in pieces)
    # The x, y, z of one point (or several points) are not independent: count the samples of
    # one series, not of all, when judging how far from white a residual may stray.
    n_eff = max(1.0, n_total / max(1, len(series)))
    lags = int(min(lags, max(2, min(len(p) for p in pieces) // 4)))
    band = 1.96 / np.sqrt(n_eff)
    q_crit = float(chi2.ppf(0.95, lags))
    lengths = sorted({len(p) for p in pieces})
    by_len = [np.stack([p for p in pieces if len(p) == n]) for n in lengths]
    stats, q, fracs, acs, acw = [], [], [], [], []
    convention = _check_convention(convention)
    for fc in grid:
        b, a = _butter(float(fc), float(fps), convention)
        # The filter's start-up transients at the ends of a run are not noise: leave them out.
        trim = int(min(np.ceil(fps / fc), lengths[0] // 8))
        res = []
        for stack in by_len:  # one filtfilt call per run length
            r = stack - signal.filtfilt(b, a, stack, axis=-1)
            res.append(r[:, trim : r.shape[1] - trim])
        rho = _stacked_autocorrelation(res, lags)
        w = _white_ac(float(fc), float(fps), lags, convention)
        d = rho - w
        stats.append(float(d @ d))
        q.append(n_eff * float(np.sum(d**2 / _bartlett(float(fc), float(fps), lags, convention))))
        fracs.append(float(np.mean(np.abs(d) > band)))
        acs.append(rho)
        acw.append(w)
    stats_a, q_a, fracs_a = np.array(stats), np.array(q), np.array(fracs)
    # Q wanders about its plateau once the signal is all passed, so a chance excursion above
    # the 95 % point at the right cut-off must not push the choice far up: accept anything
    # within KNEE_FACTOR of the whitest residual (the knee of Q is steep, a grid step or two).
    white = bool(q_a.min() <= q_crit)
    i = int(np.flatnonzero(q_a <= max(q_crit, KNEE_FACTOR * q_a.min()))[0])
    if not white:  # no residual looks like noise: there is none to find, do not smooth
        i = len(grid) - 1
    return CutoffChoice(
        cutoff_hz=float(grid[i]),
        white=white,
        fraction_outside=float(fracs_a[i]),
        grid_hz=grid,
        statistic=stats_a,
        autocorrelation=acs[i],
        white_autocorrelation=acw[i],
        band=float(band),
        n_samples=int(n_total),
        q=float(q_a[i]),
        q_critical=q_crit,
    )


@dataclass(frozen=True)
class FilterResult:
    """Filtered trajectories of ``P`` points over ``F`` frames.

    Attributes
    ----------
    X : ndarray (F, P, 3), mm
        Filtered positions; NaN where the raw data had a gap that was not filled.
    error_mm : ndarray (F, P), mm
        RMS 3D error of the filtered positions (propagated through the filter), NaN if the
        raw error estimate was missing.
    interpolated : ndarray (F, P) of bool
        Frames filled in across a short gap.
    unfiltered : ndarray (F, P) of bool
        Frames in runs too short to filter (raw values kept).
    cutoff_hz : ndarray (P, 3)
        Cut-off used per point and axis (NaN for a point with no data).
    choices : dict
        ``{label: CutoffChoice}`` of each automatic choice (empty for a fixed cut-off);
        labels are point names, ``"name:x"``, or ``"wing"`` depending on the mode.
    mode : str
        ``"fixed"``, ``"axis"``, ``"point"`` or ``"wing"``.
    warnings : list of str
    convention : str
        ``"matlab"`` or ``"two-pass"`` (`butterworth_coefficients`).
    """

    X: np.ndarray
    error_mm: np.ndarray
    interpolated: np.ndarray
    unfiltered: np.ndarray
    cutoff_hz: np.ndarray
    choices: dict = field(default_factory=dict)
    mode: str = "fixed"
    warnings: list = field(default_factory=list)
    convention: str = "matlab"


def _propagate_error(err: np.ndarray, h2: np.ndarray) -> np.ndarray:
    out = np.full(err.shape, np.nan)
    for s, e in runs(np.isfinite(err)):
        v = err[s:e] ** 2
        k = len(h2) // 2
        vp = np.pad(v, k, mode="edge")
        out[s:e] = np.sqrt(np.convolve(vp, h2, mode="valid"))
    return out


def filter_trajectories(
    X: np.ndarray,
    fps: float,
    *,
    cutoff: float | str = "auto",
    mode: str = "point",
    names: list[str] | None = None,
    error_mm: np.ndarray | None = None,
    max_gap: int = 3,
    min_run: int | None = None,
    grid: np.ndarray | None = None,
    convention: str = "matlab",
    group_labels=None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> FilterResult:
    """Zero-phase filter 3D trajectories; fixed or automatic cut-off.

    Parameters
    ----------
    X : ndarray (F, P, 3), mm
        Raw positions, NaN where missing.
    fps : float
        Frames per second.
    cutoff : float, ndarray (P,) or (P, 3), or "auto"
        -3 dB cut-off of the zero-phase filter in Hz (one for all, per point, or per point and
        axis; NaN leaves a series unfiltered), or "auto" (`choose_cutoff`).
    mode : {"point", "axis", "wing"}
        With "auto": one cut-off per point (x, y, z pooled), per point and axis, or one for
        all points.
    names : list of str, optional
        Point names for the labels and warnings.
    error_mm : ndarray (F, P), optional
        Raw RMS 3D error estimates, propagated to `FilterResult.error_mm`.
    max_gap : int
        Longest gap (frames) filled by cubic interpolation before filtering.
    min_run : int, optional
        Shortest run that is filtered (default 13 = filtfilt's padding + 1); shorter runs are
        kept raw and reported.
    convention : {"matlab", "two-pass"}
        How a cut-off becomes a filter (`butterworth_coefficients`; default as MATLAB's
        ``butter`` + ``filtfilt``).
    group_labels : sequence of str (P,), optional
        With mode "wing": one automatic cut-off per label (e.g. ``"wing"`` for the wing's
        points and ``"body"`` for the body's, which move differently); default one for all.
    progress, cancel : callables, optional

    Returns
    -------
    FilterResult
    """
    X = np.asarray(X, float)
    if X.ndim != 3 or X.shape[2] != 3:
        raise InputError(f"trajectories must have shape (frames, points, 3), got {X.shape}")
    F, P, _ = X.shape
    names = [f"point {j}" for j in range(P)] if names is None else list(names)
    min_run = _PADLEN + 1 if min_run is None else max(int(min_run), _PADLEN + 1)
    if mode not in ("point", "axis", "wing"):
        raise InputError(f"unknown cut-off mode {mode!r} (point, axis or wing)")
    convention = _check_convention(convention)
    warnings: list[str] = []
    filled = np.full_like(X, np.nan)
    interp = np.zeros((F, P), bool)
    for j in range(P):
        valid_pt = np.isfinite(X[:, j]).all(-1)
        xj = np.where(valid_pt[:, None], X[:, j], np.nan)
        for ax in range(3):
            filled[:, j, ax], m = fill_short_gaps(xj[:, ax], max_gap)
            interp[:, j] |= m
        if not valid_pt.any():
            warnings.append(
                f"{names[j]}: no 3D position in any frame (not digitized in two cameras); left out"
            )
    choices: dict[str, CutoffChoice] = {}
    cut = np.full((P, 3), np.nan)
    has = np.isfinite(filled).any(0)  # (P, 3)
    if isinstance(cutoff, str):
        if cutoff != "auto":
            raise InputError(f"cut-off must be a frequency in Hz or 'auto', got {cutoff!r}")
        groups: list[tuple[str, list[tuple[int, int]]]] = []
        if mode == "wing":
            lab = ["wing"] * P if group_labels is None else [str(g) for g in group_labels]
            for g in dict.fromkeys(lab):
                members = [(j, a) for j in range(P) for a in range(3) if has[j, a] and lab[j] == g]
                if members:
                    groups.append((g, members))
        elif mode == "point":
            groups += [(names[j], [(j, a) for a in range(3)]) for j in range(P) if has[j].all()]
        else:
            groups += [
                (f"{names[j]}:{'xyz'[a]}", [(j, a)])
                for j in range(P)
                for a in range(3)
                if has[j, a]
            ]
        for gi, (label, members) in enumerate(groups):
            check_cancel(cancel)
            try:
                ch = choose_cutoff(
                    [filled[:, j, a] for j, a in members],
                    fps,
                    grid=grid,
                    min_run=max(min_run, 2 * _PADLEN),
                    convention=convention,
                )
            except InputError as e:
                warnings.append(f"{label}: {e}; its runs are kept unfiltered")
                continue
            choices[label] = ch
            if not ch.white:
                warnings.append(
                    f"{label}: no cut-off left a white residual (no noise found: "
                    f"noise-free data?); took {ch.cutoff_hz:.1f} Hz, the highest "
                    "tried, so as not to smooth the signal away"
                )
            for j, a in members:
                cut[j, a] = ch.cutoff_hz
            report_progress(
                progress,
                0.8 * (gi + 1) / max(1, len(groups)),
                f"cut-off {label}: {ch.cutoff_hz:.1f} Hz",
            )
    elif np.ndim(cutoff) > 0:  # per point (P,) or per point and axis (P, 3), Hz
        c = np.asarray(cutoff, float)
        if c.shape not in ((P,), (P, 3)):
            raise InputError(
                f"per-point cut-offs must have shape ({P},) or ({P}, 3), got {c.shape}"
            )
        c = np.broadcast_to(c[:, None] if c.ndim == 1 else c, (P, 3))
        cut[has] = c[has]
        for v in np.unique(cut[np.isfinite(cut)]):
            butterworth_coefficients(float(v), fps, convention)  # validates the values
    else:
        cut[has] = float(cutoff)
        butterworth_coefficients(float(cutoff), fps, convention)  # validates the value
    out = np.full_like(X, np.nan)
    unf = np.zeros((F, P), bool)
    err_out = np.full((F, P), np.nan)
    cache: dict[float, tuple] = {}
    for j in range(P):
        check_cancel(cancel)
        short: list[tuple[int, int]] = []
        for a in range(3):
            x = filled[:, j, a]
            fc = cut[j, a]
            if not np.isfinite(fc):
                out[:, j, a] = x
                unf[:, j] |= np.isfinite(x)
                continue
            if fc not in cache:
                b, aa = _butter(float(fc), float(fps), convention)
                cache[fc] = (b, aa, _impulse_response(b, aa) ** 2)
            b, aa, _ = cache[fc]
            out[:, j, a], u = filtfilt_runs(x, b, aa, min_run)
            unf[:, j] |= u
        short.extend(runs(unf[:, j]))
        if short and np.isfinite(cut[j]).any():
            txt = ", ".join(f"{r0}:{r1}" for r0, r1 in short[:5]) + (
                " ..." if len(short) > 5 else ""
            )
            warnings.append(
                f"{names[j]}: {len(short)} run(s) shorter than {min_run} frames kept "
                f"unfiltered (frames {txt})"
            )
        if error_mm is not None:
            e_raw = np.asarray(error_mm, float)[:, j].copy()
            # A filled-in sample is as uncertain as the worse of its neighbours.
            for start, stop in runs(interp[:, j]):
                nb = [e_raw[i] for i in (start - 1, stop) if 0 <= i < F and np.isfinite(e_raw[i])]
                e_raw[start:stop] = max(nb) if nb else np.nan
            fc = np.nanmax(cut[j]) if np.isfinite(cut[j]).any() else np.nan
            if np.isfinite(fc):
                prop = _propagate_error(e_raw, cache[fc][2])
                err_out[:, j] = np.where(unf[:, j], e_raw, prop)
            else:
                err_out[:, j] = e_raw
            err_out[~np.isfinite(out[:, j]).all(-1), j] = np.nan
    report_progress(progress, 1.0, "filtered")
    return FilterResult(
        X=out,
        error_mm=err_out,
        interpolated=interp,
        unfiltered=unf,
        cutoff_hz=cut,
        choices=choices,
        mode="fixed" if not isinstance(cutoff, str) else mode,
        warnings=warnings,
        convention=convention,
    )
