"""First-order propagation of covariance, with the thesis's independent-quadrature form beside it.

The thesis (seed 000, section 1.4, eq. 1.25) adds the contributions of each
input in quadrature, ``σ_F² = Σ (∂F/∂X_i σ_i)²``, and applies this twice
(eq. 1.26a for x, y, then eq. 1.26b for r from σx and σy), treating x and y as
independent. The law of propagation with the full Jacobian ``J`` and input
covariance ``C`` is ``C_y = J C Jᵀ`` (GUM, eq. 13); it keeps the correlation
of x and y (both driven by the same z, zenith angle and azimuth).

Jacobians are taken analytically where a module provides them, or by central
finite differences of the real estimator functions (:func:`numerical_jacobian`).

References
----------
JCGM 100:2008 (GUM), section 5.2, eq. 13.
JCGM 101:2008 (GUM Supplement 1), Monte Carlo propagation.
Thesis (seed 000), section 1.4, eq. 1.25-1.29.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from allsky_core.errors import InputError
from allsky_core.uncertainty.checks import check_covariance, check_sigma

__all__ = [
    "numerical_jacobian",
    "batched_jacobian",
    "Propagated",
    "propagate",
    "propagate_independent",
    "monte_carlo",
]


def _steps(x, steps, rel_step, abs_step):
    if steps is not None:
        h = np.broadcast_to(np.asarray(steps, dtype=float), x.shape[-1:]).copy()
    else:
        scale = np.abs(x) if x.ndim == 1 else np.median(np.abs(x), axis=0)
        h = rel_step * np.maximum(scale, abs_step / rel_step)
    if np.any(~np.isfinite(h)) or np.any(h <= 0):
        raise InputError(f"steps: expected positive finite finite-difference steps, got {h}")
    return h


def numerical_jacobian(
    func: Callable[[np.ndarray], np.ndarray],
    x,
    *,
    steps=None,
    rel_step: float = 1e-6,
    abs_step: float = 1e-6,
) -> np.ndarray:
    """Central finite-difference Jacobian ``∂f_i/∂x_j`` of a vector function.

    Parameters
    ----------
    func : callable
        ``func(x (n,)) -> (m,)`` [output units].
    x : array_like of shape (n,)
        Point of evaluation [input units].
    steps : array_like of shape (n,), optional
        Steps per input; otherwise ``rel_step * max(|x_j|, abs_step / rel_step)`` [input units].
    rel_step, abs_step : float
        Relative step [-] and floor of the step for inputs near zero [input units].

    Returns
    -------
    ndarray of shape (m, n)
        Jacobian [output unit / input unit]; truncation error O(h²).
    """
    x = np.asarray(x, dtype=float).ravel()
    h = _steps(x, steps, rel_step, abs_step)
    cols = []
    for j in range(x.size):
        e = np.zeros_like(x)
        e[j] = h[j]
        cols.append((np.atleast_1d(func(x + e)) - np.atleast_1d(func(x - e))) / (2.0 * h[j]))
    return np.stack(cols, axis=-1)


def batched_jacobian(
    func: Callable[[np.ndarray], np.ndarray],
    x,
    *,
    steps,
) -> np.ndarray:
    """Central-difference Jacobians of a function vectorised over N points.

    Parameters
    ----------
    func : callable
        ``func(x (N, n)) -> (N, m)`` [output units].
    x : array_like of shape (N, n)
        N input vectors [input units].
    steps : array_like of shape (n,)
        Finite-difference step per input [input units].

    Returns
    -------
    ndarray of shape (N, m, n)
        Jacobian of every point [output unit / input unit].
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 2:
        raise InputError(f"x: expected shape (N, n), got {x.shape}")
    h = _steps(x, steps, 1e-6, 1e-6)
    cols = []
    for j in range(x.shape[1]):
        e = np.zeros(x.shape[1])
        e[j] = h[j]
        cols.append((np.asarray(func(x + e)) - np.asarray(func(x - e))) / (2.0 * h[j]))
    return np.stack(cols, axis=-1)


@dataclasses.dataclass(frozen=True)
class Propagated:
    """Result of a first-order propagation.

    Attributes
    ----------
    value : ndarray of shape (m,)
        ``f(x)`` [output units].
    covariance : ndarray of shape (m, m)
        ``J C Jᵀ`` [output units²].
    jacobian : ndarray of shape (m, n)
        ``∂f/∂x`` at ``x``.
    """

    value: np.ndarray
    covariance: np.ndarray
    jacobian: np.ndarray

    @property
    def sigma(self) -> np.ndarray:
        """Standard uncertainties, sqrt of the diagonal [output units]."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    @property
    def correlation(self) -> np.ndarray:
        """Correlation matrix of the outputs [-]."""
        s = self.sigma
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.covariance / np.outer(s, s)


def propagate(func, x, cov, *, jacobian=None, steps=None, rel_step: float = 1e-6) -> Propagated:
    """First-order (GUM) propagation with the full Jacobian and input covariance.

    Parameters
    ----------
    func : callable
        ``func(x (n,)) -> (m,)``, the real estimator [output units].
    x : array_like of shape (n,)
        Inputs [input units].
    cov : array_like of shape (n, n)
        Input covariance [input units²].
    jacobian : array_like of shape (m, n), optional
        Analytic Jacobian; central differences of ``func`` when omitted.
    steps, rel_step
        Finite-difference steps, see :func:`numerical_jacobian`.
    """
    x = np.asarray(x, dtype=float).ravel()
    c = check_covariance("cov", cov, x.size)
    j = numerical_jacobian(func, x, steps=steps, rel_step=rel_step) if jacobian is None else np.atleast_2d(jacobian)
    return Propagated(np.atleast_1d(np.asarray(func(x), dtype=float)), j @ c @ j.T, j)


def propagate_independent(func, x, sigma, *, jacobian=None, steps=None) -> Propagated:
    """The thesis's quadrature sum (eq. 1.25): every output from independent inputs, no cross terms.

    Returns the per-output variances ``Σ_j (J_ij σ_j)²`` on the diagonal and
    zeros elsewhere (the form that, applied in two steps, gives eq. 1.26b).

    Parameters
    ----------
    func : callable
        ``func(x (n,)) -> (m,)`` [output units].
    x : array_like of shape (n,)
        Inputs [input units].
    sigma : array_like of shape (n,)
        Standard uncertainty of each input, >= 0 [input units].
    """
    x = np.asarray(x, dtype=float).ravel()
    s = check_sigma("sigma", np.broadcast_to(sigma, x.shape), allow_zero=True)
    j = numerical_jacobian(func, x, steps=steps) if jacobian is None else np.atleast_2d(jacobian)
    return Propagated(np.atleast_1d(np.asarray(func(x), dtype=float)), np.diag(((j * s) ** 2).sum(axis=1)), j)


def monte_carlo(func, x, cov, n_samples: int = 2000, *, rng=None, vectorised: bool = False) -> np.ndarray:
    """Samples of ``func`` over Gaussian inputs ``N(x, cov)`` (GUM Supplement 1).

    Parameters
    ----------
    func : callable
        ``func(x (n,)) -> (m,)``, or ``func(X (M, n)) -> (M, m)`` when ``vectorised``.
    x : array_like of shape (n,)
        Mean of the inputs [input units].
    cov : array_like of shape (n, n)
        Input covariance [input units²].
    n_samples : int
        Number of samples M.
    rng : numpy.random.Generator or int, optional
        Random generator or seed.

    Returns
    -------
    ndarray of shape (M, m)
        Output samples [output units].
    """
    x = np.asarray(x, dtype=float).ravel()
    c = check_covariance("cov", cov, x.size)
    if int(n_samples) < 2:
        raise InputError(f"n_samples: expected at least 2, got {n_samples!r}")
    rng = np.random.default_rng(rng)
    xs = rng.multivariate_normal(x, c, size=int(n_samples), method="eigh")
    if vectorised:
        return np.atleast_2d(np.asarray(func(xs), dtype=float)).reshape(len(xs), -1)
    return np.stack([np.atleast_1d(np.asarray(func(xi), dtype=float)) for xi in xs])
