"""Uncertainty of the geometry records: the estimator's own spread plus the calibration's common error.

The geometry estimators report a bootstrap σ over their features. Calibration and
mounting errors (principal point, scale, heading, tilt) are common to every feature of a
station and are invisible to that bootstrap, so intervals built from it alone under-cover
(issue 7 item 4). Following JCGM 100:2008 (GUM) annex F the two parts add in quadrature:

    σ² = σ_estimator² + σ_calibration²,

where σ_calibration is the first-order propagation of each station's calibration
covariance (:func:`allsky_core.uncertainty.chain.calibration_covariance`):

* two or more cameras: :func:`allsky_core.uncertainty.estimates.stereo_cloud_uncertain_from_points`
  (its ``sigma_common_m``) for points on the estimated base plane along the cloud's pixels;
* one camera and the wind: the height scales with the focal length and with the slope
  of ``tan θ`` at the cloud, so σ_h/h = sqrt((σ_f/f)² + (2 tan θ σ_θ)²), with σ_θ the
  common zenith-angle error from tilt and principal point (thesis eq. 2.1-2.2 differentiated);
* positions on the plane: radial σ_d = sqrt((d σ_h/h)² + (h sec²θ σ_θ)²) and cross-range
  σ_t = d σ_heading; widths: σ_w/w = sqrt((σ_h/h)² + (σ_f/f)²) plus one map cell.

The 95 % interval widens the estimator's own (possibly asymmetric) interval by the common
part in quadrature on each side.
"""

from __future__ import annotations

import math

import numpy as np

from allsky_core.pipeline.records import Z95, _num


def cal_sigmas(cal) -> dict:
    """1σ of the calibration parameters that matter for geometry: ``cx, cy, f`` [px], ``heading, tilt`` [deg].

    Missing or non-finite entries are 0 (a plain Camera has no covariance).
    """
    out = {"cx": 0.0, "cy": 0.0, "f": 0.0, "heading": 0.0, "tilt": 0.0}
    try:
        from allsky_core.uncertainty.chain import CALIBRATION_PARAMETERS, calibration_covariance  # noqa: PLC0415

        cov = calibration_covariance(cal)
    except Exception:  # noqa: BLE001 (no covariance: zeros)
        return out
    names = [str(n) for n in CALIBRATION_PARAMETERS]
    s = np.sqrt(np.clip(np.diag(np.asarray(cov, float)), 0.0, None))
    by = dict(zip(names, s))

    def get(key):
        for n, v in by.items():
            if n == key or n.startswith(key + "_"):
                return float(v) if np.isfinite(v) else 0.0
        return 0.0

    out.update(cx=get("cx"), cy=get("cy"), f=get("f"), heading=get("heading"))
    out["tilt"] = math.hypot(get("tilt_east"), get("tilt_north")) / math.sqrt(2.0)
    return out


def zenith_sigma_rad(cal, zenith_rad: float) -> float:
    """Common zenith-angle error at ``zenith_rad`` from tilt and principal point [rad]."""
    from allsky_core.lens import dradius_dtheta  # noqa: PLC0415

    cam = getattr(cal, "camera", cal)
    s = cal_sigmas(cal)
    lens = cam.lens
    try:
        drdt = float(dradius_dtheta(lens.projection, zenith_rad, lens.f_px, getattr(lens, "k", None) or ()))
    except Exception:  # noqa: BLE001
        drdt = lens.f_px
    s_c = math.hypot(s["cx"], s["cy"]) / math.sqrt(2.0)
    return math.hypot(math.radians(s["tilt"]), s_c / max(abs(drdt), 1e-9))


def scale_rel_sigma(cal) -> float:
    """Relative 1σ of the radial scale (focal length) [-]."""
    cam = getattr(cal, "camera", cal)
    return cal_sigmas(cal)["f"] / max(cam.lens.f_px, 1e-9)


def combine(rec: dict, sigma_common, source: str, *, common_half95=None, **diag) -> dict:
    """Add a common (calibration) σ to a record in quadrature; widen its ci95; note the parts.

    ``common_half95`` (below, above) [unit], when given, are the common part's own 95 %
    half-widths (a skewed, sampled propagation); otherwise ``Z95 σ_common`` on both sides.
    """
    est, s0 = _num(rec.get("estimate")), _num(rec.get("sigma"))
    sc = _num(sigma_common)
    if est is None:
        return rec
    if sc is None:
        sc = 0.0
    s_own = 0.0 if s0 is None else s0
    total = math.hypot(s_own, sc)
    c_lo, c_hi = (Z95 * sc, Z95 * sc) if common_half95 is None else (float(common_half95[0]), float(common_half95[1]))
    ci = rec.get("ci95")
    if ci and _num(ci[0]) is not None and _num(ci[1]) is not None and s0 is not None:
        lo = est - math.hypot(est - float(ci[0]), c_lo)
        hi = est + math.hypot(float(ci[1]) - est, c_hi)
    else:
        lo, hi = est - math.hypot(Z95 * s_own, c_lo), est + math.hypot(Z95 * s_own, c_hi)
    own_src = rec.get("sigma_source") if s0 is not None else "none"
    rec["sigma"] = total if total > 0 else None
    rec["ci95"] = [lo, hi] if total > 0 else None
    rec["sigma_source"] = f"{own_src}+{source}" if total > 0 else "none"
    rec.setdefault("diagnostics", {})
    rec["diagnostics"].update(sigma_estimator=s0, sigma_calibration=sc, **diag)
    return rec


def plane_points(cal, station_enu_m, pixels, plane_up_m: float) -> np.ndarray:
    """ENU points where the rays of ``pixels`` of a camera at ``station_enu_m`` meet the plane up = ``plane_up_m``."""
    cam = getattr(cal, "camera", cal)
    pix = np.atleast_2d(np.asarray(pixels, float))
    d, ok = cam.unproject(pix)
    d = d[ok & (d[:, 2] > 1e-3)]
    o = np.asarray(station_enu_m, float)
    t = (plane_up_m - o[2]) / d[:, 2]
    p = o + t[:, None] * d
    return p[t > 0]


def calibration_cross_covariance(cal_a, station_b: str):
    """Cross-covariance (6x6, rows this station's, columns ``station_b``'s calibration parameters in
    :data:`allsky_core.uncertainty.chain.CALIBRATION_PARAMETERS` order) of two calibrations fitted
    together, or None (independent).

    :func:`allsky_core.pipeline.calibrate.run_pair_heading` records it in each calibration's
    diagnostics (``calibration_cross_covariance``: partner name -> 6x6 list): the two joint
    headings' covariance, and with a relative tilt the partner's tilt covariance.
    """
    d = getattr(cal_a, "diagnostics", None) or {}
    c = (d.get("calibration_cross_covariance") or {}).get(station_b)
    if c is None:
        return None
    c = np.asarray(c, float)
    return c if c.shape == (6, 6) and np.all(np.isfinite(c)) else None


def heading_cross_covariance_deg2(cal_a, station_b: str) -> float:
    """Covariance of a station's heading with ``station_b``'s [deg²]: 0 unless the two were fitted together."""
    c = calibration_cross_covariance(cal_a, station_b)
    return 0.0 if c is None else float(c[3, 3])


def stereo_common_uncertainty(cal_a, cal_b, enu_a, enu_b, pixels_a, plane_up_m: float, pixel_sigma_px: float,
                              *, propagation: str = "auto", rng=0, heading_cov_ab_deg2: float = 0.0,
                              cov_cal_ab=None) -> dict | None:
    """Calibration part of the base uncertainty for two stations, at points on the base plane along ``pixels_a``.

    ``propagation="auto"`` (:func:`allsky_core.uncertainty.estimates.stereo_cloud_uncertain`) samples
    the inputs where the first-order relative σ of the base exceeds 10 %: the base is then skewed
    (h ~ B / parallax) and the common part's 95 % half-widths below and above the estimate differ.
    They are what is left of the sampled percentile interval after the random part
    (``Z95 σ_random``) is taken out in quadrature. ``heading_cov_ab_deg2`` is the two headings'
    covariance (:func:`heading_cross_covariance_deg2`): with it, a common turn of both stations
    moves the points, and only the relative heading's error reaches the base. ``cov_cal_ab``
    (6x6, :func:`calibration_cross_covariance`), when given, replaces it.

    Returns
    -------
    dict or None
        ``{"sigma_m", "calibration_included", "propagation", "half95_m": (below, above) or None}``;
        None when no point is usable.
    """
    from allsky_core.uncertainty.estimates import (  # noqa: PLC0415
        heading_cross_covariance,
        stereo_cloud_uncertain_from_points,
    )

    pts = plane_points(cal_a, enu_a, pixels_a, plane_up_m)
    if pts.shape[0] == 0:
        return None
    cab = cov_cal_ab if cov_cal_ab is not None else (
        heading_cross_covariance(heading_cov_ab_deg2) if heading_cov_ab_deg2 else None)
    u = stereo_cloud_uncertain_from_points(pts, cal_a, cal_b, enu_a, enu_b, pixel_sigma_px=pixel_sigma_px,
                                           propagation=propagation, rng=rng, cov_cal_ab=cab)
    out = {"sigma_m": float(u["sigma_common_m"][2]), "calibration_included": bool(u["calibration_included"]),
           "propagation": u["propagation"], "half95_m": None,
           "heading_cov_ab_deg2": float(cab[3, 3]) if cab is not None else 0.0}
    if u["propagation"] == "sampled":
        b = u["cloud_base_altitude_m"]
        sr = Z95 * float(u["sigma_random_m"][2])
        below = math.sqrt(max((b.value - b.ci95.lo) ** 2 - sr**2, 0.0))
        above = math.sqrt(max((b.ci95.hi - b.value) ** 2 - sr**2, 0.0))
        sampled = math.sqrt(max(float(b.sigma) ** 2 - float(u["sigma_random_m"][2]) ** 2, 0.0))
        # Taking the random part out of a sampled interval can leave nothing (its spread is
        # sampling noise of the same size): the common part is then at least its first-order value,
        # never zero while the calibration has a covariance.
        fo = stereo_cloud_uncertain_from_points(pts, cal_a, cal_b, enu_a, enu_b, pixel_sigma_px=pixel_sigma_px,
                                                propagation="first_order", rng=rng, cov_cal_ab=cab)
        floor = float(fo["sigma_common_m"][2])
        out["sigma_first_order_m"] = floor
        out["half95_m"] = (max(below, Z95 * floor), max(above, Z95 * floor))
        out["sigma_m"] = max(sampled, floor)
    return out


def stereo_common_sigma_m(cal_a, cal_b, enu_a, enu_b, pixels_a, plane_up_m: float, pixel_sigma_px: float):
    """First-order calibration part of the base σ for two stations (see :func:`stereo_common_uncertainty`) [m].

    Returns (sigma_common_m, calibration_included) or (None, False) when no point is usable.
    """
    u = stereo_common_uncertainty(cal_a, cal_b, enu_a, enu_b, pixels_a, plane_up_m, pixel_sigma_px,
                                  propagation="first_order")
    if u is None:
        return None, False
    return u["sigma_m"], u["calibration_included"]


def one_camera_common_sigma_m(cal, height_m: float, zenith_rad: float) -> float:
    """Calibration part of the one-camera base σ at height ``height_m`` above the station [m]."""
    st = zenith_sigma_rad(cal, zenith_rad)
    rel = math.hypot(scale_rel_sigma(cal), 2.0 * math.tan(zenith_rad) * st)
    return abs(height_m) * rel


def position_sigmas_m(cal, distance_m: float, height_m: float, sigma_height_m: float) -> tuple:
    """(radial, cross-range) 1σ of a point on the base plane from the base σ and the calibration [m]."""
    th = math.atan2(distance_m, max(height_m, 1e-9))
    s = cal_sigmas(cal)
    radial = math.hypot(distance_m * sigma_height_m / max(height_m, 1e-9),
                        height_m / math.cos(th) ** 2 * zenith_sigma_rad(cal, th))
    cross = distance_m * math.radians(s["heading"])
    return radial, cross
