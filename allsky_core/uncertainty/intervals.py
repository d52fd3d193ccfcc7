"""A value with its 1σ and 95 % interval, and ways to get the interval.

Four ways to turn an uncertainty into a 95 % interval:

* :func:`ci95_from_sigma` - the symmetric Gaussian interval ``x ± 1.96 σ``;
* :func:`interval_rectangular_normal` - the quantiles of a rectangular error (only its bounds
  known) plus a normal one, for which ``x ± 1.96 σ`` is too wide (a rectangular error alone
  needs ``± 1.65 σ``);
* :func:`interval_from_ellipse_bounds` - propagate the two points of the 95 %
  input ellipse that lie along the output's gradient through the real
  (non-linear) function, which keeps the skew of, e.g., a cloud base from a
  disparity (z ∝ 1/disparity);
* :func:`interval_from_samples` - percentiles of Monte Carlo samples.

References
----------
JCGM 100:2008, Evaluation of measurement data - Guide to the expression of
uncertainty in measurement (GUM), section 5 (law of propagation).
JCGM 100:2008, annex G.2.3 (a combination dominated by a rectangular
component is not normal; its coverage factor follows from its own distribution).
JCGM 101:2008, Supplement 1 to the GUM - Propagation of distributions using
a Monte Carlo method, section 7.7 (coverage intervals from percentiles).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from allsky_core.errors import InputError
from allsky_core.uncertainty.checks import check_covariance, check_sigma
from allsky_core.uncertainty.propagation import numerical_jacobian

__all__ = [
    "Z95",
    "Interval",
    "Uncertain",
    "check_sigma",
    "check_covariance",
    "ci95_from_sigma",
    "interval_rectangular_normal",
    "interval_vector_magnitude",
    "interval_from_ellipse_bounds",
    "interval_from_samples",
]

#: Two-sided 95 % quantile of the standard normal distribution [-].
Z95 = 1.959963984540054


@dataclasses.dataclass(frozen=True)
class Interval:
    """A closed interval ``[lo, hi]`` with its coverage probability.

    Parameters
    ----------
    lo, hi : float
        Bounds [unit of the quantity]; ``-inf`` / ``+inf`` for an unbounded side
        (e.g. a cloud base whose rays may be parallel within the input ellipse).
    level : float
        Coverage probability, e.g. 0.95 [-].
    method : str
        How it was obtained: ``"gaussian"``, ``"rectangular+normal"``, ``"ellipse_bounds"`` or
        ``"percentile"``.
    """

    lo: float
    hi: float
    level: float = 0.95
    method: str = "gaussian"

    def __post_init__(self):
        if math.isnan(self.lo) or math.isnan(self.hi) or self.hi < self.lo or self.lo == math.inf or self.hi == -math.inf:
            raise InputError(f"Interval: expected lo <= hi (an infinite bound marks an unbounded side), got [{self.lo!r}, {self.hi!r}]")
        if not 0 < self.level < 1:
            raise InputError(f"Interval.level: expected 0 < level < 1, got {self.level!r}")

    @property
    def width(self) -> float:
        """hi - lo [unit]."""
        return self.hi - self.lo

    def contains(self, x) -> np.ndarray | bool:
        """True where ``lo <= x <= hi``."""
        return (np.asarray(x) >= self.lo) & (np.asarray(x) <= self.hi)

    def as_list(self) -> list:
        """``[lo, hi]`` for JSON (``ci95`` in estimates.json)."""
        return [float(self.lo), float(self.hi)]


@dataclasses.dataclass(frozen=True)
class Uncertain:
    """An estimate with its 1σ standard uncertainty and a 95 % interval.

    Parameters
    ----------
    value : float
        Best estimate [unit].
    sigma : float
        Standard uncertainty (1σ), >= 0 [unit].
    ci95 : Interval, optional
        95 % interval; the Gaussian ``value ± 1.96 σ`` when omitted.
    unit : str
        Unit of ``value`` and ``sigma``, e.g. ``"m"``.
    """

    value: float
    sigma: float
    ci95: Interval | None = None
    unit: str = ""

    def __post_init__(self):
        if not math.isfinite(self.value):
            raise InputError(f"Uncertain.value: expected a finite value, got {self.value!r}")
        check_sigma("Uncertain.sigma", self.sigma, allow_zero=True)
        if self.ci95 is None:
            object.__setattr__(self, "ci95", ci95_from_sigma(self.value, self.sigma))

    @property
    def relative_sigma(self) -> float:
        """σ / |value| [-] (inf for a zero value)."""
        return self.sigma / abs(self.value) if self.value != 0 else math.inf

    def to_record(self) -> dict:
        """``{"estimate", "sigma", "ci95"}`` as used in estimates.json."""
        return {"estimate": float(self.value), "sigma": float(self.sigma), "ci95": self.ci95.as_list()}


def ci95_from_sigma(value: float, sigma: float, level: float = 0.95) -> Interval:
    """Symmetric Gaussian interval ``value ± z σ`` (z = 1.96 for 95 %).

    Parameters
    ----------
    value : float
        Estimate [unit].
    sigma : float
        Standard uncertainty, >= 0 [unit].
    level : float
        Coverage probability [-].
    """
    check_sigma("sigma", sigma, allow_zero=True)
    from scipy.special import ndtri

    z = Z95 if level == 0.95 else float(ndtri(0.5 + level / 2.0))
    return Interval(float(value) - z * float(sigma), float(value) + z * float(sigma), level, "gaussian")


def interval_rectangular_normal(lo: float, hi: float, sigma: float, level: float = 0.95) -> Interval:
    """Central interval of ``U + N``: ``U`` uniform on ``[lo, hi]`` (a quantity of which only the
    bounds are known), ``N`` a normal error of standard deviation ``sigma`` about zero.

    With ``a = (hi - lo) / 2`` and ``m = (lo + hi) / 2`` the interval is ``m ± h``, where ``h``
    solves ``P(|U - m + N| <= h) = level`` on the closed-form CDF of the convolution,
    ``F(x) = sigma / (2 a) [G((x + a) / sigma) - G((x - a) / sigma)]``, ``G(y) = y Phi(y) + phi(y)``.
    The sum's standard deviation is ``hypot(a / sqrt(3), sigma)``; for 95 % ``h`` runs from
    ``1.96 sigma`` (``a = 0``) down to ``0.95 a`` (``sigma = 0``: 1.65 of the rectangular sigma),
    so ``± 1.96`` of the combined sigma over-covers a mostly rectangular error, and an interval
    centred on a value other than ``m`` misplaces it.

    Parameters
    ----------
    lo, hi : float
        Bounds of the rectangular part, ``lo <= hi`` [unit].
    sigma : float
        Standard deviation of the normal part, >= 0 [unit].
    level : float
        Coverage probability, in (0, 1) [-].
    """
    check_sigma("sigma", sigma, allow_zero=True)
    lo, hi, s = float(lo), float(hi), float(sigma)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise InputError(f"lo, hi: expected finite bounds with lo <= hi, got [{lo!r}, {hi!r}]")
    if not 0.0 < level < 1.0:
        raise InputError(f"level: expected a coverage probability in (0, 1), got {level!r}")
    a, m = (hi - lo) / 2.0, (lo + hi) / 2.0
    if a == 0.0:
        iv = ci95_from_sigma(m, s, level)
        return Interval(iv.lo, iv.hi, level, "rectangular+normal")
    if s == 0.0:
        h = level * a
    else:
        from scipy.optimize import brentq
        from scipy.special import ndtr

        def g(y):
            return y * ndtr(y) + math.exp(-0.5 * y * y) / math.sqrt(2.0 * math.pi)

        def cdf(x):
            return s / (2.0 * a) * (g((x + a) / s) - g((x - a) / s))

        h = brentq(lambda x: 2.0 * cdf(x) - 1.0 - level, 0.0, a + 10.0 * s, xtol=1e-12 * (a + s))
    return Interval(m - h, m + h, level, "rectangular+normal")


def _magnitude_cdf(rho: float, mean, cov_inv, n_angles: int) -> float:
    """``P(|X| <= rho)`` for ``X ~ N(mean, C)`` in 2-D, ``cov_inv = C^-1`` (see :func:`interval_vector_magnitude`)."""
    from scipy.special import ndtr

    if rho <= 0.0:
        return 0.0
    th = (np.arange(n_angles) + 0.5) * (2.0 * math.pi / n_angles)
    u = np.stack([np.cos(th), np.sin(th)], axis=1)
    a = np.einsum("ni,ij,nj->n", u, cov_inv, u)
    b = u @ cov_inv @ mean
    c = float(mean @ cov_inv @ mean)
    # Along the ray r u: the density is exp(-(a r^2 - 2 b r + c) / 2) / (2 pi sqrt|C|), and
    # int_0^rho r exp(-(a r^2 - 2 b r) / 2) dr = [exp(b^2/2a) / a] (e(0) - e(rho) + b sqrt(2 pi / a) (Phi(s(rho)) - Phi(s(0))))
    # with e(r) = exp(-a (r - b/a)^2 / 2) and s(r) = sqrt(a) (r - b/a).
    sa = np.sqrt(a)
    m0 = b / a
    e0, e1 = np.exp(-0.5 * a * m0 ** 2), np.exp(-0.5 * a * (rho - m0) ** 2)
    ring = (e0 - e1 + b * np.sqrt(2.0 * math.pi / a) * (ndtr(sa * (rho - m0)) - ndtr(-sa * m0))) / a
    # times exp(b^2 / 2a - c / 2); the mean over the angles is the integral over them over 2 pi.
    per_angle = np.exp(0.5 * b * m0 - 0.5 * c) * ring
    return float(np.clip(per_angle.mean() * math.sqrt(float(np.linalg.det(cov_inv))), 0.0, 1.0))


def interval_vector_magnitude(mean, cov, level: float = 0.95, *, n_angles: int = 512) -> Interval:
    """Interval of the length ``|X|`` of a 2-D vector ``X ~ N(mean, cov)`` (a tilt, a displacement).

    A length is not normal about its estimate: near zero it is a Rice (isotropic) or
    Hoyt-like (anisotropic) variable, never negative and skewed upwards, so ``|mean| ± 1.96 σ``
    reaches below zero and stops short above (a level prior of 1.2° a component gives
    ``0 ± 2.4°`` where 95 % of its tilts lie below 3.0°, the Rayleigh quantile ``2.448 σ``).
    The CDF ``P(|X| <= rho)`` is integrated exactly along each ray from the origin and by the
    midpoint rule over ``n_angles`` directions (periodic, so it converges geometrically); the
    quantiles are found by root bracketing. Of the two intervals with probability ``level`` --
    the central one and the one from zero -- the shorter is returned: both are valid, and which
    one is chosen depends on ``mean`` and ``cov`` alone.

    Parameters
    ----------
    mean : array_like of shape (2,)
        The vector's estimate [unit].
    cov : array_like of shape (2, 2)
        Its covariance, symmetric positive definite [unit^2].
    level : float
        Coverage probability, in (0, 1) [-].
    n_angles : int
        Directions of the angular quadrature, at least 16 [-].
    """
    from scipy.optimize import brentq

    m = np.asarray(mean, float)
    if m.shape != (2,) or not np.all(np.isfinite(m)):
        raise InputError(f"mean: expected two finite components, got {mean!r}")
    c = check_covariance("cov", cov, 2)
    if not 0.0 < level < 1.0:
        raise InputError(f"level: expected a coverage probability in (0, 1), got {level!r}")
    if int(n_angles) < 16:
        raise InputError(f"n_angles: expected at least 16 directions, got {n_angles!r}")
    evals = np.linalg.eigvalsh(c)
    if not evals[0] > 0.0:
        raise InputError(f"cov: expected a positive definite covariance, got eigenvalues {evals.tolist()}")
    ci = np.linalg.inv(c)
    n = int(n_angles)
    top = float(np.linalg.norm(m) + 12.0 * math.sqrt(evals[-1]))
    tol = 1e-10 * top

    def quantile(p):
        return brentq(lambda r: _magnitude_cdf(r, m, ci, n) - p, 0.0, top, xtol=tol)

    tail = 1.0 - level
    central = (quantile(tail / 2.0), quantile(1.0 - tail / 2.0))
    from_zero = (0.0, quantile(level))
    lo, hi = min((central, from_zero), key=lambda iv: iv[1] - iv[0])
    return Interval(float(lo), float(hi), level, "vector magnitude")


def interval_from_ellipse_bounds(
    func: Callable[[np.ndarray], float],
    x,
    cov,
    *,
    level: float = 0.95,
    jacobian=None,
    rel_step: float = 1e-6,
) -> Interval:
    """Interval of a scalar function from the bounds of the input ellipse along its gradient.

    The 1-D marginal of the linearised output is ``g(x) + J δ``; the input
    points that reach its ``z``-sigma bounds are ``x ± z C Jᵀ / sqrt(J C Jᵀ)``.
    Evaluating the real function at those two points keeps the asymmetry of a
    non-linear estimator (exact when the function is a monotonic function of a
    linear combination of Gaussian inputs, e.g. z = b / disparity).

    Parameters
    ----------
    func : callable
        ``func(x) -> float``, the real estimator of one quantity [unit].
    x : array_like of shape (n,)
        Input values [units of the inputs].
    cov : array_like of shape (n, n)
        Input covariance [units²].
    level : float
        Coverage probability [-].
    jacobian : array_like of shape (n,), optional
        Gradient of ``func`` at ``x``; central differences when omitted [unit/input unit].
    rel_step : float
        Relative finite-difference step (see :func:`propagation.numerical_jacobian`) [-].
    """
    from scipy.special import ndtri


    x = np.asarray(x, dtype=float).ravel()
    c = check_covariance("cov", cov, x.size)
    if jacobian is None:
        j = numerical_jacobian(lambda p: np.atleast_1d(func(p)), x, rel_step=rel_step)[0]
    else:
        j = np.asarray(jacobian, dtype=float).ravel()
    var = float(j @ c @ j)
    y0 = float(func(x))
    if var <= 0:
        return Interval(y0, y0, level, "ellipse_bounds")
    z = float(ndtri(0.5 + level / 2.0))
    step = z * (c @ j) / math.sqrt(var)
    a, b = float(func(x + step)), float(func(x - step))
    lo, hi = min(a, b), max(a, b)
    if a < y0 and b < y0:  # passed a singularity towards +inf (e.g. disparity through zero)
        lo, hi = hi, math.inf
    elif a > y0 and b > y0:
        lo, hi = -math.inf, lo
    return Interval(lo, hi, level, "ellipse_bounds")


def interval_from_samples(samples, level: float = 0.95) -> Interval:
    """Percentile interval of Monte Carlo samples (GUM Supplement 1, 7.7).

    Parameters
    ----------
    samples : array_like of shape (M,)
        Samples of the quantity; non-finite ones are dropped [unit].
    level : float
        Coverage probability [-].
    """
    s = np.asarray(samples, dtype=float).ravel()
    s = s[np.isfinite(s)]
    if s.size < 20:
        raise InputError(f"samples: expected at least 20 finite samples, got {s.size}")
    lo, hi = np.quantile(s, [0.5 - level / 2.0, 0.5 + level / 2.0])
    return Interval(float(lo), float(hi), level, "percentile")
