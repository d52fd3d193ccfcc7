"""Non-linear propagation where first order fails: sampled (Monte Carlo) propagation and the unscented transform.

First-order propagation (``J C Jᵀ``) is exact for linear estimators. A cloud
base from two rays, ``h ≈ B / parallax``, is far from linear once the
relative σ of the parallax exceeds ~10-20 %: its distribution is skewed and
heavy-tailed (with a Gaussian parallax the exact variance does not even
exist: the density of ``1/p`` falls as ``1/h²``). This module propagates the
input covariance through the same forward model instead:

* :func:`sample_rows` - GUM Supplement 1: draw the inputs ``N(x, C)``,
  evaluate the real estimator, report the sample σ, a robust σ (half the
  width of the central 68.27 % interval, the σ of a Gaussian with the same
  central spread, stable under heavy tails), and the percentile 95 % interval
  (asymmetric). Evaluated at the estimate, the percentile interval of a
  monotonic function of a linear combination of Gaussian inputs is an exact
  confidence interval (its ends map back to ``p̂ ± 1.96 σ_p``); the same holds
  to first order in general.
* :func:`unscented_rows` - the scaled unscented transform (2n + 1
  deterministic sigma points): mean and covariance exact to second order for
  smooth functions, cheap, but no percentiles.

Functions are *row functions* ``func(X (M, n)) -> (M, m)``, as in
:mod:`allsky_core.uncertainty.chain`; a row the estimator rejects is NaN
(it is dropped and counted in ``valid_fraction``).

References
----------
JCGM 101:2008 (GUM Supplement 1), sections 7.6 (standard uncertainty from the
samples) and 7.7 (coverage intervals from percentiles).
Julier, S. J. & Uhlmann, J. K. (2004), Unscented filtering and nonlinear
estimation, Proc. IEEE 92(3), 401-422, doi:10.1109/JPROC.2003.823141
(scaled unscented transform, eq. 12-15).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from allsky_core.errors import InputError
from allsky_core.uncertainty.intervals import check_covariance

__all__ = [
    "ROBUST_LEVEL",
    "SampledPropagation",
    "covariance_sqrt",
    "nan_quantiles",
    "robust_sigma",
    "sample_rows",
    "unscented_rows",
]

#: Central probability of ±1σ of a Gaussian, P(|Z| <= 1) [-]: the robust σ is half this interval's width.
ROBUST_LEVEL = math.erf(1.0 / math.sqrt(2.0))


def nan_quantiles(samples, probs, axis: int = 0) -> np.ndarray:
    """Quantiles (linear interpolation, as ``numpy.quantile``) ignoring NaN, vectorised.

    Same values as ``numpy.nanquantile`` without its per-slice loop.

    Returns
    -------
    ndarray of shape (len(probs), ...) [unit of the samples]; NaN where a slice has no finite value.
    """
    s = np.moveaxis(np.asarray(samples, dtype=float), axis, -1)
    srt = np.sort(s, axis=-1)  # NaN last
    cnt = np.sum(np.isfinite(s), axis=-1)
    out = []
    for p in np.atleast_1d(probs):
        pos = p * np.maximum(cnt - 1, 0)
        i0 = np.floor(pos).astype(int)
        i1 = np.minimum(i0 + 1, np.maximum(cnt - 1, 0))
        w = pos - i0
        a = np.take_along_axis(srt, i0[..., None], -1)[..., 0]
        b = np.take_along_axis(srt, i1[..., None], -1)[..., 0]
        q = a + w * (b - a)
        out.append(np.where(cnt > 0, q, np.nan))
    return np.stack(out)


def robust_sigma(samples, axis: int = 0) -> np.ndarray:
    """Half the width of the central 68.27 % interval of samples, ignoring NaN [unit of the samples].

    Equal to σ for Gaussian samples; unlike the sample standard deviation it stays
    finite and stable for heavy-tailed estimates (a cloud base ∝ 1/parallax).
    """
    q = nan_quantiles(samples, [0.5 - ROBUST_LEVEL / 2.0, 0.5 + ROBUST_LEVEL / 2.0], axis=axis)
    return 0.5 * (q[1] - q[0])


def covariance_sqrt(cov) -> np.ndarray:
    """A matrix ``A`` with ``A Aᵀ = cov`` for a positive semi-definite covariance, (n, n) or (N, n, n).

    Symmetric eigen-decomposition (works with exact zeros: inputs known exactly).
    """
    c = np.asarray(cov, dtype=float)
    w, v = np.linalg.eigh(0.5 * (c + np.swapaxes(c, -1, -2)))
    return v * np.sqrt(np.clip(w, 0.0, None))[..., None, :]


@dataclasses.dataclass(frozen=True)
class SampledPropagation:
    """Sampled propagation of N input rows through a row function (m outputs).

    Attributes
    ----------
    value : ndarray of shape (N, m)
        ``func(x)``, the estimate itself [output units].
    median, mean : ndarray of shape (N, m)
        Of the valid samples [output units].
    sigma : ndarray of shape (N, m)
        Sample standard deviation of the valid samples [output units] (unstable for heavy tails).
    robust_sigma : ndarray of shape (N, m)
        Half width of the central 68.27 % interval [output units].
    ci95_lo, ci95_hi : ndarray of shape (N, m)
        2.5 and 97.5 % percentiles [output units] (NaN where too few samples were valid).
    covariance : ndarray of shape (N, m, m)
        Sample covariance of the valid samples [output units²].
    valid_fraction : ndarray of shape (N,)
        Share of samples the function did not reject [-].
    n_samples : int
        Samples per row.
    """

    value: np.ndarray
    median: np.ndarray
    mean: np.ndarray
    sigma: np.ndarray
    robust_sigma: np.ndarray
    ci95_lo: np.ndarray
    ci95_hi: np.ndarray
    covariance: np.ndarray
    valid_fraction: np.ndarray
    n_samples: int


def _rows_and_cov(x, cov):
    x = np.atleast_2d(np.asarray(x, dtype=float))
    n = x.shape[1]
    c = np.asarray(cov, dtype=float)
    if c.ndim == 2:
        check_covariance("cov", c, n)
    elif c.ndim != 3 or c.shape != (x.shape[0], n, n):
        raise InputError(f"cov: expected shape ({n}, {n}) or ({x.shape[0]}, {n}, {n}), got {c.shape}")
    elif not np.all(np.isfinite(c)):
        raise InputError("cov: covariance has non-finite entries")
    return x, c


def sample_rows(
    func,
    x,
    cov,
    *,
    n_samples: int = 400,
    rng=None,
    level: float = 0.95,
    min_valid_fraction: float = 0.5,
    antithetic: bool = True,
    common: bool = True,
    max_rows_per_call: int = 400_000,
) -> SampledPropagation:
    """Propagate ``N(x_i, C_i)`` through ``func`` by sampling, for N rows at once (GUM-S1).

    By default the same standard-normal draws are used for every row (common
    random numbers): rows that share a calibration vector keep sharing it in
    each sample, so the row function builds one camera per sample, not per
    row; the rows' sampling errors are then correlated (one realisation for all).

    Parameters
    ----------
    func : callable
        ``func(X (M, n)) -> (M, m)``, the real estimator; NaN rows are rejected samples.
    x : array_like of shape (N, n)
        Input rows (the estimate's inputs) [input units].
    cov : array_like of shape (n, n) or (N, n, n)
        Input covariance [input units²].
    n_samples : int
        Samples per row, >= 40 (even with ``antithetic``).
    rng : numpy.random.Generator or int, optional
    level : float
        Coverage probability of the percentile interval, 0 < level < 1 [-].
    min_valid_fraction : float
        Rows with fewer valid samples get NaN statistics [-].
    antithetic : bool
        Use ``±z`` pairs (halves the sampling noise of the symmetric part).
    common : bool
        One set of draws for all rows (fast when rows share a calibration); False: independent draws per row.
    max_rows_per_call : int
        Evaluate ``func`` in chunks of at most this many rows (memory).

    Raises
    ------
    InputError
        Bad shapes, a covariance that is not positive semi-definite, too few samples, bad level.
    """
    x, c = _rows_and_cov(x, cov)
    m_samp = int(n_samples)
    if m_samp < 40:
        raise InputError(f"n_samples: expected at least 40 samples per row, got {n_samples!r}")
    if not 0 < level < 1:
        raise InputError(f"level: expected 0 < level < 1, got {level!r}")
    if not 0 < min_valid_fraction <= 1:
        raise InputError(f"min_valid_fraction: expected 0 < fraction <= 1, got {min_valid_fraction!r}")
    rng = np.random.default_rng(rng)
    n_rows, n = x.shape
    lead = () if common else (n_rows,)
    if antithetic:
        z = rng.standard_normal(lead + (m_samp - m_samp // 2, n))
        z = np.concatenate([z, -z[..., : m_samp // 2, :]], axis=-2)
    else:
        z = rng.standard_normal(lead + (m_samp, n))
    a = covariance_sqrt(c)
    if common:
        z = np.broadcast_to(z, (n_rows, m_samp, n))
    if a.ndim == 2:
        xs = x[:, None, :] + z @ a.T
    else:
        xs = x[:, None, :] + np.einsum("ksj,kij->ksi", z, a)
    flat = xs.reshape(-1, n)
    step = max(1, int(max_rows_per_call))
    outs = [np.asarray(func(flat[i : i + step]), dtype=float) for i in range(0, flat.shape[0], step)]
    y = np.concatenate([o.reshape(o.shape[0], -1) for o in outs]).reshape(n_rows, m_samp, -1)
    value = np.asarray(func(x), dtype=float).reshape(n_rows, -1)
    good = np.all(np.isfinite(y), axis=2)
    frac = good.mean(axis=1)
    y = np.where(good[..., None], y, np.nan)
    enough = frac >= min_valid_fraction
    y[~enough] = np.nan
    with np.errstate(invalid="ignore"), _quiet():
        mean = np.nanmean(y, axis=1)
        med = nan_quantiles(y, [0.5], axis=1)[0]
        sig = np.nanstd(y, axis=1, ddof=1)
        rob = robust_sigma(y, axis=1)
        lo, hi = nan_quantiles(y, [0.5 - level / 2.0, 0.5 + level / 2.0], axis=1)
        d = np.nan_to_num(y - mean[:, None, :])
        cnt = np.maximum(good.sum(axis=1) - 1, 1)[:, None, None]
        cov_out = np.einsum("ksi,ksj->kij", d, d) / cnt
    cov_out[~enough] = np.nan
    return SampledPropagation(value, med, mean, sig, rob, lo, hi, cov_out, frac, m_samp)


class _quiet:
    """Silence numpy's 'All-NaN slice' warnings for rows with no valid sample."""

    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._w.__exit__(*exc)


def unscented_rows(func, x, cov, *, alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0):
    """Scaled unscented transform of N input rows: mean and covariance of ``func`` (Julier & Uhlmann 2004).

    Sigma points ``x ± sqrt(n + λ) A_j`` (A the covariance square root) and ``x``,
    ``λ = α² (n + κ) - n``; weights ``W0m = λ / (n + λ)``, ``W0c = W0m + 1 - α² + β``,
    ``Wj = 1 / (2 (n + λ))``. With the defaults the mean and variance of a quadratic
    function of Gaussian inputs are exact.

    Parameters
    ----------
    func : callable
        ``func(X (M, n)) -> (M, m)``.
    x : array_like of shape (N, n)
        Input rows [input units].
    cov : array_like of shape (n, n) or (N, n, n)
        Input covariance [input units²].
    alpha, beta, kappa : float
        Spread (0 < alpha <= 1), prior-knowledge (2 for Gaussian) and secondary scaling parameters.

    Returns
    -------
    mean : ndarray of shape (N, m); covariance : ndarray of shape (N, m, m)
        [output units], [output units²]; NaN for a row where a sigma point was rejected.
    """
    x, c = _rows_and_cov(x, cov)
    n_rows, n = x.shape
    lam = alpha * alpha * (n + kappa) - n
    if not (0 < alpha <= 1) or n + lam <= 0:
        raise InputError(f"alpha, kappa: expected 0 < alpha <= 1 and n + lambda > 0, got alpha={alpha!r}, kappa={kappa!r}")
    a = covariance_sqrt(c) * math.sqrt(n + lam)
    a = np.broadcast_to(a, (n_rows, n, n))
    cols = np.swapaxes(a, 1, 2)  # (N, n points, n inputs): the columns of A
    pts = np.concatenate([x[:, None, :], x[:, None, :] + cols, x[:, None, :] - cols], axis=1)  # (N, 2n+1, n)
    y = np.asarray(func(pts.reshape(-1, n)), dtype=float).reshape(n_rows, 2 * n + 1, -1)
    wm = np.full(2 * n + 1, 1.0 / (2.0 * (n + lam)))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = wm[0] + 1.0 - alpha * alpha + beta
    mean = np.einsum("s,ksi->ki", wm, y)
    d = y - mean[:, None, :]
    cov_out = np.einsum("s,ksi,ksj->kij", wc, d, d)
    return mean, cov_out
