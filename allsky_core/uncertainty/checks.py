"""Argument checks shared by the uncertainty modules: standard deviations and covariances."""

from __future__ import annotations

import numpy as np

from allsky_core.errors import InputError

__all__ = ["check_covariance", "check_sigma"]


def check_sigma(name: str, sigma, *, allow_zero: bool = False):
    """Return ``sigma`` as a float array, raising if any value is not a positive finite number.

    Parameters
    ----------
    name : str
        Name of the argument, used in the error message.
    sigma : array_like
        Standard deviation(s) [any unit].
    allow_zero : bool
        Accept exact zeros (an input known exactly).

    Raises
    ------
    InputError
        A value is negative, NaN or infinite, or zero when ``allow_zero`` is False.
    """
    s = np.asarray(sigma, dtype=float)
    bad = ~np.isfinite(s) | (s < 0) | ((s == 0) & (not allow_zero))
    if np.any(bad):
        first = s[bad].ravel()[0] if s.ndim else float(s)
        need = "non-negative" if allow_zero else "positive"
        raise InputError(f"{name}: expected a {need} finite standard deviation, got {first!r}")
    return s


def check_covariance(name: str, cov, n: int | None = None):
    """Return ``cov`` as a symmetric positive semi-definite (n, n) array or raise.

    Parameters
    ----------
    name : str
        Argument name for the message.
    cov : array_like of shape (n, n)
        Covariance matrix [unit²].
    n : int, optional
        Expected size.
    """
    c = np.asarray(cov, dtype=float)
    if c.ndim != 2 or c.shape[0] != c.shape[1] or (n is not None and c.shape[0] != n):
        want = f"({n}, {n})" if n is not None else "(n, n)"
        raise InputError(f"{name}: expected a covariance of shape {want}, got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise InputError(f"{name}: covariance has non-finite entries")
    if not np.allclose(c, c.T, rtol=1e-9, atol=1e-12 * max(1.0, float(np.abs(c).max(initial=0.0)))):
        raise InputError(f"{name}: covariance is not symmetric")
    if c.size:
        w = np.linalg.eigvalsh(0.5 * (c + c.T))
        if w[0] < -1e-9 * max(1.0, abs(w[-1])):
            raise InputError(f"{name}: covariance is not positive semi-definite (eigenvalue {w[0]:g})")
        if np.any(np.diag(c) < 0):
            raise InputError(f"{name}: negative variance on the diagonal")
    return c
