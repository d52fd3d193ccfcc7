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
from allsky_core.uncertainty.intervals import Interval, Uncertain, check_covariance

__all__ = ["estimate_record", "heading_cross_covariance", "stereo_points_uncertain", "stereo_cloud_uncertain", "stereo_cloud_uncertain_from_points",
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
                           aggregate: str = "median", propagation: str = "first_order", n_samples: int = 400,
                           rng=None, cov_position_a=None, cov_position_b=None,
                           sampled_above_rel_sigma: float = 0.10, cov_cal_ab=None) -> dict:
    """Cloud-level base altitude, east and north from M matched features, each an :class:`Uncertain`.

    Parameters
    ----------
    As :func:`stereo_points_uncertain`, plus
    station_altitude_m : float
        Altitude of the ENU origin above sea level, added to the base [m].
    aggregate : {"median", "mean"}
        How the features are combined.
    propagation : {"first_order", "sampled", "auto"}
        ``"sampled"``: the calibration (common to all features), the station positions
        and every feature's pixel noise are drawn together, all features are
        triangulated with the estimator's rules and aggregated per draw
        (:func:`allsky_core.uncertainty.nonlinear.sample_rows`); σ is the robust σ
        (half the central 68.27 % interval), ci95 the percentile interval.
        ``"auto"``: sampled where the first-order relative σ of the base exceeds
        ``sampled_above_rel_sigma``. The first-order σ stays in ``sigma_first_order_m``.
    n_samples : int
        Draws of the sampled propagation.
    rng : numpy.random.Generator or int, optional
    cov_position_a, cov_position_b : array_like of shape (3, 3), optional
        Station-position (GPS) covariance [m²] (:func:`chain.gps_covariance`).
    sampled_above_rel_sigma : float
        Threshold of ``"auto"`` [-].
    cov_cal_ab : array_like of shape (6, 6), optional
        Cross-covariance of A's and B's calibration parameters (rows A, columns B, in
        :data:`chain.CALIBRATION_PARAMETERS` order); zero when omitted. Two headings fitted
        together from the two suns and a measured relative heading
        (:func:`allsky_core.pipeline.calibrate.joint_pair_headings`) are strongly correlated:
        B's heading is A's plus the turn, so a common error of both (A's sun heading) turns the
        whole rig and moves the cloud positions, not the base heights; only the relative
        heading's error reaches the base. :func:`heading_cross_covariance` builds it.

    Returns
    -------
    dict
        ``{"cloud_base_altitude_m": Uncertain, "east_m": Uncertain, "north_m": Uncertain,
        "sigma_random_m": (3,), "sigma_common_m": (3,), "calibration_included": bool, "n_points": M,
        "propagation": "first_order" | "sampled", "sigma_first_order_m": (3,)}``; sampled also
        ``"sigma_sample_m": (3,)`` (sample σ) and ``"valid_fraction"``.
    """
    if propagation not in ("first_order", "sampled", "auto"):
        raise InputError(f"propagation: expected 'first_order', 'sampled' or 'auto', got {propagation!r}")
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
    cab = _cross_cov(cov_cal_ab, ca, cb)
    ccal = np.zeros((12, 12))
    ccal[:6, :6], ccal[6:, 6:] = ca, cb
    ccal[:6, 6:], ccal[6:, :6] = cab, cab.T
    rand = np.einsum("kmi,ij,knj->mn", jp, cpix, jp) / m**2
    if aggregate == "median":
        rand = rand * (math.pi / 2.0)
    jbar = jc.mean(axis=0)
    common = jbar @ ccal @ jbar.T
    rig = ch.StereoRig(cal_a, cal_b, tuple(position_a_enu_m), tuple(position_b_enu_m))
    positions = cov_position_a is not None or cov_position_b is not None
    cpos = np.zeros((6, 6))
    if positions:
        for i, c in enumerate((cov_position_a, cov_position_b)):
            if c is not None:
                cpos[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = check_covariance(f"cov_position_{'ab'[i]}", c, 3)
        x_full = rig.nominal_inputs(pix_a, pix_b, positions=True)
        jpos = ch.jacobian_rows(lambda xx: ch.stereo_points(rig, np.hstack([x_full[:, :16], xx]), positions=True),
                                x_full[:, 16:], np.full(6, ch.POSITION_STEP_M))
        jpbar = jpos.mean(axis=0)
        common = common + jpbar @ cpos @ jpbar.T
    cov = rand + common
    val = np.median(res.value, axis=0) if aggregate == "median" else res.value.mean(axis=0)
    s = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    s_first = s.copy()
    ci = [None, None, None]
    method, extra = "first_order", {}
    rel = s[2] / max(abs(val[2] - 0.5 * (rig.position_a_enu_m[2] + rig.position_b_enu_m[2])), 1e-9)
    if propagation == "sampled" or (propagation == "auto" and rel > float(sampled_above_rel_sigma)):
        sp = _sample_cloud(rig, pix_a, pix_b, float(pixel_sigma_px), ca, cb, cpos if positions else None,
                           aggregate, n_samples, rng, cab)
        if np.all(np.isfinite(sp.robust_sigma[0])):
            method = "sampled"
            s = sp.robust_sigma[0]
            off = np.array([0.0, 0.0, station_altitude_m])
            ci = [Interval(float(lo), float(hi), 0.95, "percentile")
                  for lo, hi in zip(sp.ci95_lo[0] + off, sp.ci95_hi[0] + off)]
            extra = {"sigma_sample_m": sp.sigma[0], "valid_fraction": float(sp.valid_fraction[0])}
    up = Uncertain(float(val[2] + station_altitude_m), float(s[2]), ci95=_inside(ci[2], val[2] + station_altitude_m),
                   unit="m")
    return {
        "cloud_base_altitude_m": up,
        "east_m": Uncertain(float(val[0]), float(s[0]), ci95=_inside(ci[0], val[0]), unit="m"),
        "north_m": Uncertain(float(val[1]), float(s[1]), ci95=_inside(ci[1], val[1]), unit="m"),
        "sigma_random_m": np.sqrt(np.diag(rand)),
        "sigma_common_m": np.sqrt(np.clip(np.diag(common), 0, None)),
        "calibration_included": bool(included),
        "n_points": int(m),
        "propagation": method,
        "sigma_first_order_m": s_first,
        **extra,
    }


def _inside(interval, value):
    """The percentile interval, widened to contain the estimate itself (a median of few features may sit outside)."""
    if interval is None:
        return None
    return Interval(min(interval.lo, float(value)), max(interval.hi, float(value)), interval.level, interval.method)


def heading_cross_covariance(cov_heading_ab_deg2: float) -> np.ndarray:
    """The 6x6 calibration cross-covariance of two stations whose headings covary by ``cov_heading_ab_deg2``.

    Only the heading entry (:data:`chain.CALIBRATION_PARAMETERS` index 3) is set [deg²].
    """
    out = np.zeros((6, 6))
    out[3, 3] = float(cov_heading_ab_deg2)
    return out


def _cross_cov(cov_cal_ab, ca, cb) -> np.ndarray:
    """Checked 6x6 cross-covariance (zeros when None); the joint 12x12 must be positive semi-definite."""
    if cov_cal_ab is None:
        return np.zeros((6, 6))
    c = np.asarray(cov_cal_ab, float)
    if c.shape != (6, 6) or not np.all(np.isfinite(c)):
        raise InputError(f"cov_cal_ab: expected a finite (6, 6) cross-covariance, got shape {c.shape}")
    full = np.block([[ca[:6, :6], c], [c.T, cb[:6, :6]]])
    if np.linalg.eigvalsh(0.5 * (full + full.T)).min() < -1e-9 * max(1.0, float(np.abs(full).max())):
        raise InputError("cov_cal_ab: with the two calibration covariances it is not positive semi-definite "
                         "(a correlation beyond +-1)")
    return c


def _sample_cloud(rig, pix_a, pix_b, pixel_sigma_px, cov_a, cov_b, cov_pos, aggregate, n_samples, rng, cov_ab=None):
    """Sampled propagation of a cloud's aggregated point: calibration and positions common, pixel noise per feature."""
    from allsky_core.uncertainty.nonlinear import sample_rows

    pa, pb = np.atleast_2d(pix_a).astype(float), np.atleast_2d(pix_b).astype(float)
    m = pa.shape[0]
    qa, qb = ch.camera_params(rig.camera_a), ch.camera_params(rig.camera_b)
    pos = cov_pos is not None
    x = np.concatenate([np.hstack([pa, pb]).ravel(), qa, qb] + ([np.r_[rig.position_a_enu_m, rig.position_b_enu_m]]
                                                               if pos else []))
    n = x.size
    cov = np.zeros((n, n))
    cov[: 4 * m, : 4 * m] = np.eye(4 * m) * pixel_sigma_px**2
    cov[4 * m : 4 * m + 6, 4 * m : 4 * m + 6] = cov_a
    cov[4 * m + 6 : 4 * m + 12, 4 * m + 6 : 4 * m + 12] = cov_b
    if cov_ab is not None:
        cov[4 * m : 4 * m + 6, 4 * m + 6 : 4 * m + 12] = cov_ab
        cov[4 * m + 6 : 4 * m + 12, 4 * m : 4 * m + 6] = np.asarray(cov_ab).T
    if pos:
        cov[4 * m + 12 :, 4 * m + 12 :] = cov_pos
    agg = np.nanmedian if aggregate == "median" else np.nanmean

    def f(xx):
        k = xx.shape[0]
        pix = xx[:, : 4 * m].reshape(k, m, 4)
        rest = np.broadcast_to(xx[:, None, 4 * m :], (k, m, n - 4 * m))
        rows = np.concatenate([pix, rest], axis=2).reshape(k * m, -1)
        pts = ch.stereo_points(rig, rows, positions=pos, front_only=True).reshape(k, m, 3)
        ok = np.all(np.isfinite(pts), axis=2).sum(axis=1) > 0
        out = np.full((k, 3), np.nan)
        if ok.any():
            with np.errstate(all="ignore"):
                out[ok] = agg(pts[ok], axis=1)
        return out

    return sample_rows(f, x[None], cov, n_samples=n_samples, rng=rng)


def stereo_cloud_uncertain_from_points(points_enu_m, cal_a, cal_b, position_a_enu_m, position_b_enu_m, *,
                                       pixel_sigma_px: float, station_altitude_m: float = 0.0, cov_cal_a=None,
                                       cov_cal_b=None, aggregate: str = "median", cov_cal_ab=None,
                                       **propagation_kw) -> dict:
    """As :func:`stereo_cloud_uncertain`, for the triangulated feature points of an estimator.

    The points (e.g. ``CloudBaseResult.points_enu_m`` of one cloud) are
    projected back into both cameras to get the pixels the Jacobians are
    evaluated at; points outside either field of view are dropped.

    Parameters
    ----------
    points_enu_m : array_like of shape (M, 3)
        Triangulated feature points of one cloud, ENU of the first station [m].
    Other parameters as :func:`stereo_cloud_uncertain` (``propagation``, ``n_samples``, ``rng``,
    ``cov_position_a``, ``cov_position_b``, ``sampled_above_rel_sigma`` are passed on; ``cov_cal_ab``
    the two calibrations' cross-covariance).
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
                                  cov_cal_a=cov_cal_a, cov_cal_b=cov_cal_b, aggregate=aggregate,
                                  cov_cal_ab=cov_cal_ab, **propagation_kw)
