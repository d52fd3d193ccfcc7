"""Uncertainty of the numbers that go into ``estimates.json``: per-point and per-cloud σ and 95 % intervals.

A cloud's base from many matched features is an average (or median) of many
triangulated points. Pixel noise is independent between features and
averages down; calibration and mounting errors are common to all features
and do not. A bootstrap over the features only sees the first part; the
first-order model here keeps both:

    C_mean = (1/M²) Σ_i J_pix,i C_pix J_pix,iᵀ  +  J̄_cal C_cal J̄_calᵀ,

with ``J̄_cal`` the mean calibration Jacobian. For a median the random part
is scaled by π/2 (asymptotic efficiency of the median of Gaussian data).

References
----------
JCGM 100:2008 (GUM), eq. 13 and annex F (common systematic effects).
Thesis (seed 000), section 2.2.1.4 (several measurements per cloud, averaged).
"""

from __future__ import annotations

import math

import numpy as np

from allsky_core.errors import InputError, TooFewPointsError
from allsky_core.uncertainty import chain as ch
from allsky_core.uncertainty.intervals import Uncertain

__all__ = ["estimate_record", "stereo_points_uncertain", "stereo_cloud_uncertain", "stereo_cloud_uncertain_from_points",
           "calibration_cov_or_zero"]


def estimate_record(estimator: str, method: str, quantity: str, station: str, cloud: str, pixel, value: Uncertain,
                    diagnostics: dict | None = None) -> dict:
    """One record of ``estimates.json`` (docs: team interfaces) with ``estimate``, ``sigma`` and ``ci95``.

    Parameters
    ----------
    estimator, method, quantity, station, cloud : str
        Record keys, e.g. ``"cloud_base", "stereo_sparse", "cloud_base_altitude_m", "A+B", "A:1"``.
    pixel : sequence of 2 floats or None
        Representative pixel (u, v) in the first station's image [px].
    value : Uncertain
        Estimate with 1σ and 95 % interval [unit of the quantity].
    diagnostics : dict, optional
    """
    if not isinstance(value, Uncertain):
        raise InputError(f"value: expected an Uncertain, got {type(value).__name__}")
    rec = {"estimator": estimator, "method": method, "quantity": quantity, "station": station, "cloud": cloud,
           "pixel": None if pixel is None else [float(pixel[0]), float(pixel[1])]}
    rec.update(value.to_record())
    rec["diagnostics"] = dict(diagnostics or {})
    rec["diagnostics"].setdefault("ci95_method", value.ci95.method)
    return rec


def calibration_cov_or_zero(calibration, override=None):
    """The 6x6 calibration covariance of a ``Calibration``, ``override`` if given, else zeros (and a flag)."""
    if override is not None:
        return ch.calibration_covariance(override) if not isinstance(override, np.ndarray) else override, True
    if getattr(calibration, "covariance", None) is not None and getattr(calibration, "parameter_names", None):
        return ch.calibration_covariance(calibration), True
    return np.zeros((6, 6)), False


def stereo_points_uncertain(cal_a, cal_b, position_a_enu_m, position_b_enu_m, pix_a, pix_b, *,
                            pixel_sigma_px: float, cov_cal_a=None, cov_cal_b=None):
    """Per-feature two-camera points with first-order covariance (pixel + calibration).

    Parameters
    ----------
    cal_a, cal_b : Calibration or Camera
        Their ``covariance`` is used when present (see :func:`chain.calibration_covariance`).
    position_a_enu_m, position_b_enu_m : array_like of shape (3,)
        Station positions [m].
    pix_a, pix_b : array_like of shape (M, 2)
        Matched pixels [px].
    pixel_sigma_px : float
        Matching σ per coordinate [px].
    cov_cal_a, cov_cal_b : array_like of shape (6, 6), optional
        Override (e.g. :func:`chain.mount_covariance` for a plain Camera).

    Returns
    -------
    chain.ChainResult, bool
        The result (E, N, U with ellipse-bound intervals) and whether calibration covariance was included.
    """
    ca, ha = calibration_cov_or_zero(cal_a, cov_cal_a)
    cb, hb = calibration_cov_or_zero(cal_b, cov_cal_b)
    rig = ch.StereoRig(cal_a, cal_b, tuple(position_a_enu_m), tuple(position_b_enu_m))
    return ch.stereo_uncertainty(rig, pix_a, pix_b, pixel_sigma_px=pixel_sigma_px, cov_cal_a=ca, cov_cal_b=cb), ha and hb


def stereo_cloud_uncertain(cal_a, cal_b, position_a_enu_m, position_b_enu_m, pix_a, pix_b, *, pixel_sigma_px: float,
                           station_altitude_m: float = 0.0, cov_cal_a=None, cov_cal_b=None,
                           aggregate: str = "median") -> dict:
    """Cloud-level base altitude, east and north from M matched features, each an :class:`Uncertain`.

    Parameters
    ----------
    As :func:`stereo_points_uncertain`, plus
    station_altitude_m : float
        Altitude of the ENU origin above sea level, added to the base [m].
    aggregate : {"median", "mean"}
        How the features are combined.

    Returns
    -------
    dict
        ``{"cloud_base_altitude_m": Uncertain, "east_m": Uncertain, "north_m": Uncertain,
        "sigma_random_m": (3,), "sigma_common_m": (3,), "calibration_included": bool, "n_points": M}``.
    """
    if aggregate not in ("median", "mean"):
        raise InputError(f"aggregate: expected 'median' or 'mean', got {aggregate!r}")
    res, included = stereo_points_uncertain(cal_a, cal_b, position_a_enu_m, position_b_enu_m, pix_a, pix_b,
                                            pixel_sigma_px=pixel_sigma_px, cov_cal_a=cov_cal_a, cov_cal_b=cov_cal_b)
    m = res.value.shape[0]
    if m < 1:
        raise TooFewPointsError("pix_a: no matched features to aggregate")
    ca, _ = calibration_cov_or_zero(cal_a, cov_cal_a)
    cb, _ = calibration_cov_or_zero(cal_b, cov_cal_b)
    j = res.jacobian
    jp, jc = j[:, :, :4], j[:, :, 4:]
    cpix = np.eye(4) * float(pixel_sigma_px) ** 2
    ccal = np.zeros((12, 12))
    ccal[:6, :6], ccal[6:, 6:] = ca, cb
    rand = np.einsum("kmi,ij,knj->mn", jp, cpix, jp) / m**2
    if aggregate == "median":
        rand = rand * (math.pi / 2.0)
    jbar = jc.mean(axis=0)
    common = jbar @ ccal @ jbar.T
    cov = rand + common
    val = np.median(res.value, axis=0) if aggregate == "median" else res.value.mean(axis=0)
    s = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    up = Uncertain(float(val[2] + station_altitude_m), float(s[2]), unit="m")
    return {
        "cloud_base_altitude_m": up,
        "east_m": Uncertain(float(val[0]), float(s[0]), unit="m"),
        "north_m": Uncertain(float(val[1]), float(s[1]), unit="m"),
        "sigma_random_m": np.sqrt(np.diag(rand)),
        "sigma_common_m": np.sqrt(np.clip(np.diag(common), 0, None)),
        "calibration_included": bool(included),
        "n_points": int(m),
    }


def stereo_cloud_uncertain_from_points(points_enu_m, cal_a, cal_b, position_a_enu_m, position_b_enu_m, *,
                                       pixel_sigma_px: float, station_altitude_m: float = 0.0, cov_cal_a=None,
                                       cov_cal_b=None, aggregate: str = "median") -> dict:
    """As :func:`stereo_cloud_uncertain`, for the triangulated feature points of an estimator.

    The points (e.g. ``CloudBaseResult.points_enu_m`` of one cloud) are
    projected back into both cameras to get the pixels the Jacobians are
    evaluated at; points outside either field of view are dropped.

    Parameters
    ----------
    points_enu_m : array_like of shape (M, 3)
        Triangulated feature points of one cloud, ENU of the first station [m].
    Other parameters as :func:`stereo_cloud_uncertain`.
    """
    p = np.atleast_2d(np.asarray(points_enu_m, dtype=float))
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"points_enu_m: expected shape (M, 3), got {p.shape}")
    p = p[np.all(np.isfinite(p), axis=1)]
    rig = ch.StereoRig(cal_a, cal_b, tuple(position_a_enu_m), tuple(position_b_enu_m))
    pa, pb, ok = rig.project(p)
    if not ok.any():
        raise TooFewPointsError("points_enu_m: no point lies inside both cameras' fields of view")
    return stereo_cloud_uncertain(cal_a, cal_b, position_a_enu_m, position_b_enu_m, pa[ok], pb[ok],
                                  pixel_sigma_px=pixel_sigma_px, station_altitude_m=station_altitude_m,
                                  cov_cal_a=cov_cal_a, cov_cal_b=cov_cal_b, aggregate=aggregate)
