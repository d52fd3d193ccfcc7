"""The thesis's uncertainty analysis (seed 000, section 1.4, eq. 1.21-1.33), and its full-covariance version.

Notation follows the thesis: ``theta`` is the azimuth measured from the x axis
(the thesis's θ; x = z cos θ tan φ), ``zenith`` is the thesis's inclination φ
and ``altitude`` its z. The radial distance from the camera's foot point is
r = z tan φ (eq. 1.23d, 1.24).

Two things in the thesis are corrected side by side rather than silently:

* eq. 1.26b combines σx and σy as if independent. Both come from the same
  z, θ and φ, so they are correlated; with the full covariance (GUM, eq. 13)
  the azimuth drops out of σr exactly, because r = z tan φ does not depend on
  θ: ``σr² = σz² tan²φ + z² sec⁴φ σφ²`` (:func:`sigma_r_full`).
* the thesis's eq. 1.29 therefore carries a spurious azimuth term
  ``2 z² sin²θ cos²θ tan²φ σθ²`` and scales the other two terms by
  ``cos⁴θ + sin⁴θ`` (between 1/2 and 1).

References
----------
Thesis (seed 000), section 1.4: eq. 1.21 (angular resolution), 1.22 (pixel
footprint), 1.23-1.24 (spherical coordinates), 1.25 (quadrature), 1.26-1.29
(σx, σy, σr), 1.30-1.32 (sensitivity terms), 1.33 (characteristic variables).
JCGM 100:2008 (GUM), eq. 13.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize_scalar

from allsky_core.errors import BelowHorizonError, InputError
from allsky_core.lens import dradius_dtheta
from allsky_core.uncertainty.intervals import check_covariance, check_sigma

__all__ = [
    "angular_resolution_deg",
    "pixel_footprint",
    "sigma_xy_thesis",
    "sigma_r_thesis",
    "sigma_r_thesis_expanded",
    "sensitivity_terms_thesis",
    "sensitivity_terms_full",
    "sigma_r_full",
    "position_covariance_full",
    "characteristic",
    "sigma_zenith_from_pixel",
    "relative_sigma_r",
    "zenith_of_minimum_relative_sigma",
]


def _altitude(altitude_m):
    z = np.asarray(altitude_m, dtype=float)
    if np.any(~np.isfinite(z)) or np.any(z <= 0):
        bad = z[~np.isfinite(z) | (z <= 0)].ravel()[0] if z.ndim else float(z)
        raise InputError(f"altitude_m: expected an altitude above the camera > 0 m, got {bad!r}")
    return z


def _zenith(zenith_rad, max_rad=math.pi / 2):
    p = np.asarray(zenith_rad, dtype=float)
    if np.any(~np.isfinite(p)) or np.any(p < 0) or np.any(p >= max_rad):
        bad = p[~np.isfinite(p) | (p < 0) | (p >= max_rad)].ravel()[0] if p.ndim else float(p)
        raise BelowHorizonError(
            f"zenith_rad: expected 0 <= zenith < {math.degrees(max_rad):g} deg "
            f"(a point at a finite distance above the horizon), got {math.degrees(bad):g} deg"
        )
    return p


def angular_resolution_deg(fov_deg, n_px):
    """Angle subtended by one pixel, Δφ_pix = FOV / N (thesis eq. 1.21).

    Parameters
    ----------
    fov_deg : float or array_like
        Field of view spanned by the N pixels [deg].
    n_px : int or array_like
        Number of pixels across the field of view [px].

    Returns
    -------
    float or ndarray
        Angular resolution [deg/px].
    """
    fov = np.asarray(fov_deg, dtype=float)
    n = np.asarray(n_px, dtype=float)
    if np.any(~(fov > 0)) or np.any(fov > 360):
        raise InputError(f"fov_deg: expected 0 < fov_deg <= 360, got {fov_deg!r}")
    if np.any(~(n >= 1)):
        raise InputError(f"n_px: expected at least one pixel, got {n_px!r}")
    return fov / n


def pixel_footprint(fov_deg: float, n_px: int, altitude_m: float = 1.0, max_zenith_deg: float = 89.5):
    """Ground (cloud-plane) size of the n-th pixel from the zenith (thesis eq. 1.22).

    ``res_n = z (tan(n Δφ) - tan((n-1) Δφ))``, with Δφ from eq. 1.21, for every
    pixel whose outer edge lies below ``max_zenith_deg``. With ``altitude_m = 1``
    this is the thesis's characteristic resolution (fig. 1.10).

    Parameters
    ----------
    fov_deg : float
        Field of view [deg].
    n_px : int
        Pixels across the field of view [px].
    altitude_m : float
        Altitude of the plane above the camera [m].
    max_zenith_deg : float
        Largest pixel-edge angle to report (< 90) [deg].

    Returns
    -------
    inclination_deg : ndarray of shape (n,)
        Outer edge angle n Δφ of each pixel [deg].
    footprint_m : ndarray of shape (n,)
        Pixel size in the plane [m].
    """
    z = float(_altitude(altitude_m))
    if not 0 < max_zenith_deg < 90:
        raise BelowHorizonError(f"max_zenith_deg: expected 0 < max_zenith_deg < 90, got {max_zenith_deg!r}")
    d = float(angular_resolution_deg(fov_deg, n_px))
    n = np.arange(1, int(math.floor(max_zenith_deg / d)) + 1)
    incl = n * d
    res = z * (np.tan(np.radians(incl)) - np.tan(np.radians(incl - d)))
    return incl, res


def _sigmas(sigma_altitude_m, sigma_theta_rad, sigma_zenith_rad):
    return (
        check_sigma("sigma_altitude_m", sigma_altitude_m, allow_zero=True),
        check_sigma("sigma_theta_rad", sigma_theta_rad, allow_zero=True),
        check_sigma("sigma_zenith_rad", sigma_zenith_rad, allow_zero=True),
    )


def sigma_xy_thesis(altitude_m, zenith_rad, theta_rad, sigma_altitude_m, sigma_theta_rad, sigma_zenith_rad):
    """σx and σy of a point in the cloud-base plane (thesis eq. 1.26a, 1.27).

    Parameters
    ----------
    altitude_m : array_like
        Altitude z of the plane above the camera [m].
    zenith_rad : array_like
        Inclination φ of the point [rad], 0 <= φ < π/2.
    theta_rad : array_like
        Azimuth θ from the x axis [rad].
    sigma_altitude_m, sigma_theta_rad, sigma_zenith_rad : array_like
        Standard uncertainties of z [m], θ [rad] and φ [rad], >= 0.

    Returns
    -------
    sigma_x_m, sigma_y_m : ndarray
        [m].
    """
    z, p, t = _altitude(altitude_m), _zenith(zenith_rad), np.asarray(theta_rad, dtype=float)
    sz, st, sp = _sigmas(sigma_altitude_m, sigma_theta_rad, sigma_zenith_rad)
    tan, sec2 = np.tan(p), 1.0 / np.cos(p) ** 2
    sx2 = (sz * np.cos(t) * tan) ** 2 + (z * st * np.sin(t) * tan) ** 2 + (z * sp * np.cos(t) * sec2) ** 2
    sy2 = (sz * np.sin(t) * tan) ** 2 + (z * st * np.cos(t) * tan) ** 2 + (z * sp * np.sin(t) * sec2) ** 2
    return np.sqrt(sx2), np.sqrt(sy2)


def sigma_r_thesis(altitude_m, zenith_rad, theta_rad, sigma_altitude_m, sigma_theta_rad, sigma_zenith_rad):
    """σr as the thesis computes it: σx, σy combined as independent (eq. 1.26b).

    ``σr² = (σx cos θ)² + (σy sin θ)²`` with σx, σy from eq. 1.27. Parameters
    as :func:`sigma_xy_thesis`. Returns σr [m].
    """
    t = np.asarray(theta_rad, dtype=float)
    sx, sy = sigma_xy_thesis(altitude_m, zenith_rad, theta_rad, sigma_altitude_m, sigma_theta_rad, sigma_zenith_rad)
    return np.sqrt((sx * np.cos(t)) ** 2 + (sy * np.sin(t)) ** 2)


def sensitivity_terms_thesis(altitude_m, zenith_rad, theta_rad, sigma_altitude_m, sigma_theta_rad, sigma_zenith_rad):
    """The three terms of the thesis's eq. 1.29, each alone (eq. 1.30, 1.31, 1.32).

    Parameters as :func:`sigma_xy_thesis`.

    Returns
    -------
    dict
        ``{"altitude": σr from z only (eq. 1.30), "azimuth": from θ only (1.31),
        "zenith": from φ only (1.32), "total": sqrt of their squares (1.29)}`` [m].
    """
    z, p, t = _altitude(altitude_m), _zenith(zenith_rad), np.asarray(theta_rad, dtype=float)
    sz, st, sp = _sigmas(sigma_altitude_m, sigma_theta_rad, sigma_zenith_rad)
    c4s4 = np.cos(t) ** 4 + np.sin(t) ** 4
    a = sz * np.sqrt(np.tan(p) ** 2 * c4s4)
    b = st * np.sqrt(2.0 * z**2 * np.sin(t) ** 2 * np.cos(t) ** 2 * np.tan(p) ** 2)
    c = sp * np.sqrt(z**2 / np.cos(p) ** 4 * c4s4)
    return {"altitude": a, "azimuth": b, "zenith": c, "total": np.sqrt(a**2 + b**2 + c**2)}


def sigma_r_thesis_expanded(altitude_m, zenith_rad, theta_rad, sigma_altitude_m, sigma_theta_rad, sigma_zenith_rad):
    """σr from the rearranged form, thesis eq. 1.29 (equal to :func:`sigma_r_thesis`) [m]."""
    return sensitivity_terms_thesis(
        altitude_m, zenith_rad, theta_rad, sigma_altitude_m, sigma_theta_rad, sigma_zenith_rad
    )["total"]


def sensitivity_terms_full(altitude_m, zenith_rad, sigma_altitude_m, sigma_theta_rad, sigma_zenith_rad):
    """The sensitivity terms with the full Jacobian of r = z tan φ.

    ``∂r/∂z = tan φ``, ``∂r/∂θ = 0``, ``∂r/∂φ = z sec² φ``: the azimuth term
    is zero and no ``cos⁴θ + sin⁴θ`` factor appears.

    Returns
    -------
    dict
        ``{"altitude", "azimuth", "zenith", "total"}`` [m].
    """
    z, p = _altitude(altitude_m), _zenith(zenith_rad)
    sz, st, sp = _sigmas(sigma_altitude_m, sigma_theta_rad, sigma_zenith_rad)
    a = sz * np.tan(p)
    b = np.zeros(np.broadcast(a, st).shape)
    c = sp * z / np.cos(p) ** 2
    return {"altitude": a, "azimuth": b, "zenith": c, "total": np.sqrt(a**2 + c**2)}


def sigma_r_full(altitude_m, zenith_rad, sigma_altitude_m, sigma_zenith_rad, cov_altitude_zenith_m_rad=0.0):
    """σr of r = z tan φ by first-order propagation with the full Jacobian.

    ``σr² = tan²φ σz² + z² sec⁴φ σφ² + 2 tan φ z sec²φ cov(z, φ)``.

    Parameters
    ----------
    altitude_m, zenith_rad : array_like
        z [m] and φ [rad].
    sigma_altitude_m, sigma_zenith_rad : array_like
        [m], [rad], >= 0.
    cov_altitude_zenith_m_rad : array_like
        Covariance of z and φ [m rad].

    Returns
    -------
    ndarray
        σr [m].
    """
    z, p = _altitude(altitude_m), _zenith(zenith_rad)
    sz = check_sigma("sigma_altitude_m", sigma_altitude_m, allow_zero=True)
    sp = check_sigma("sigma_zenith_rad", sigma_zenith_rad, allow_zero=True)
    jz, jp = np.tan(p), z / np.cos(p) ** 2
    var = (jz * sz) ** 2 + (jp * sp) ** 2 + 2 * jz * jp * np.asarray(cov_altitude_zenith_m_rad, dtype=float)
    return np.sqrt(np.clip(var, 0.0, None))


def position_covariance_full(altitude_m: float, zenith_rad: float, theta_rad: float, cov_z_theta_zenith):
    """Covariance of (x, y, r) of a point, x = z cos θ tan φ, y = z sin θ tan φ (eq. 1.24), with the full Jacobian.

    Parameters
    ----------
    altitude_m, zenith_rad, theta_rad : float
        z [m], φ [rad], θ [rad].
    cov_z_theta_zenith : array_like of shape (3, 3)
        Covariance of (z [m], θ [rad], φ [rad]).

    Returns
    -------
    cov_xy : ndarray of shape (2, 2)
        Covariance of (x, y) [m²]; its off-diagonal term is what eq. 1.26b drops.
    sigma_r_m : float
        ``sqrt(∇r C_xy ∇rᵀ)`` with ``∇r = (cos θ, sin θ)`` [m].
    jacobian : ndarray of shape (2, 3)
        ∂(x, y)/∂(z, θ, φ).
    """
    z, p = float(_altitude(altitude_m)), float(_zenith(zenith_rad))
    t = float(theta_rad)
    c = check_covariance("cov_z_theta_zenith", cov_z_theta_zenith, 3)
    tan, sec2 = math.tan(p), 1.0 / math.cos(p) ** 2
    j = np.array(
        [
            [math.cos(t) * tan, -z * math.sin(t) * tan, z * math.cos(t) * sec2],
            [math.sin(t) * tan, z * math.cos(t) * tan, z * math.sin(t) * sec2],
        ]
    )
    cxy = j @ c @ j.T
    g = np.array([math.cos(t), math.sin(t)])
    return cxy, float(math.sqrt(max(g @ cxy @ g, 0.0))), j


def characteristic(sigma_r_m, r_m, altitude_m):
    """Characteristic variables σr* = σr / r and r* = r / z (thesis eq. 1.33a, b).

    Returns
    -------
    sigma_r_star, r_star : ndarray
        [-], [-].
    """
    z = _altitude(altitude_m)
    r = np.asarray(r_m, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray(sigma_r_m, dtype=float) / r, r / z


def sigma_zenith_from_pixel(projection: str, zenith_rad, f_px: float, sigma_px: float, k=()):
    """Zenith-angle uncertainty from a radial pixel uncertainty: σφ = σ_px / (dr/dθ).

    Parameters
    ----------
    projection : str
        Lens projection (see :mod:`allsky_core.lens`).
    zenith_rad : array_like
        Angle from the optical axis [rad].
    f_px : float
        Focal length [px].
    sigma_px : float
        Radial pixel uncertainty [px], > 0.
    """
    check_sigma("sigma_px", sigma_px)
    return float(sigma_px) / dradius_dtheta(projection, zenith_rad, f_px, k)


def relative_sigma_r(zenith_rad, *, sigma_zenith_rad, relative_sigma_altitude=0.0, normalise="distance"):
    """Relative uncertainty of the radial distance with the full Jacobian (θ-independent).

    ``σr / r = sqrt((σz/z)² + (2 σφ / sin 2φ)²)`` for ``normalise="distance"``
    (the thesis's σr* of eq. 1.33a); ``"slant"`` divides σr by the slant range
    z sec φ instead; ``"altitude"`` by z.

    Parameters
    ----------
    zenith_rad : array_like
        φ [rad], 0 < φ < π/2.
    sigma_zenith_rad : array_like or callable
        σφ [rad], or ``f(φ) -> σφ`` (e.g. from the lens via :func:`sigma_zenith_from_pixel`).
    relative_sigma_altitude : float
        σz / z [-].
    normalise : {"distance", "slant", "altitude"}
        Denominator.
    """
    p = _zenith(zenith_rad)
    sp = sigma_zenith_rad(p) if callable(sigma_zenith_rad) else np.asarray(sigma_zenith_rad, dtype=float)
    rel_z = float(relative_sigma_altitude)
    # σr / z
    s_over_z = np.sqrt((rel_z * np.tan(p)) ** 2 + (sp / np.cos(p) ** 2) ** 2)
    if normalise == "distance":
        with np.errstate(divide="ignore"):
            return s_over_z / np.tan(p)
    if normalise == "slant":
        return s_over_z * np.cos(p)
    if normalise == "altitude":
        return s_over_z
    raise InputError(f"normalise: expected 'distance', 'slant' or 'altitude', got {normalise!r}")


def zenith_of_minimum_relative_sigma(
    *, sigma_zenith_rad, relative_sigma_altitude=0.0, normalise="distance", max_zenith_deg=89.0
) -> float:
    """Zenith angle at which :func:`relative_sigma_r` is smallest [deg].

    Tests the thesis's claim (section 1.4, discussion of fig. 1.12) that the
    relative uncertainty is lowest near 45 deg inclination. Returns 0 when the
    minimum lies at the zenith (monotonic increase).
    """
    f = lambda deg: float(
        relative_sigma_r(
            math.radians(deg),
            sigma_zenith_rad=sigma_zenith_rad,
            relative_sigma_altitude=relative_sigma_altitude,
            normalise=normalise,
        )
    )
    grid = np.linspace(0.05, max_zenith_deg, 1779)
    vals = np.array([f(g) for g in grid])
    i = int(np.argmin(vals))
    if i == 0:
        return 0.0
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-6})
    return float(res.x)
