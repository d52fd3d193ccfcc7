"""Monte Carlo check of the first-order predictions: simulate, estimate, compare σ and coverage.

For a two-camera rig and true cloud points, each trial draws the true mount
errors of both cameras (heading, tilt east, tilt north), projects the point
through the true (perturbed) cameras, adds Gaussian pixel noise, and
estimates the point with the *nominal* cameras (what a field team believes).
The empirical σ of the estimates is compared with the first-order σ of
:func:`chain.stereo_uncertainty`, and the 95 % intervals (computed at each
trial's own estimate, as an estimator would) are checked for coverage.

References
----------
JCGM 101:2008 (GUM Supplement 1), section 8 (validation of the GUM
uncertainty framework by Monte Carlo).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from allsky_core.errors import InputError
from allsky_core.uncertainty import chain as ch
from allsky_core.uncertainty.intervals import Z95, check_sigma

__all__ = ["StereoValidation", "validate_stereo", "simulate_stereo_observations"]


@dataclasses.dataclass(frozen=True)
class StereoValidation:
    """Predicted vs empirical uncertainty of two-camera points.

    Attributes (shape (P, 3) over P points and outputs east, north, up, unless stated)
    ----------
    truth_enu_m : ndarray of shape (P, 3)
        True points [m].
    predicted_sigma_m : first-order σ at the true point [m].
    empirical_sigma_m : sample σ of the estimates [m].
    bias_m : mean estimate minus truth [m].
    coverage_gaussian : fraction of trials whose ``estimate ± 1.96 σ`` (σ at the estimate) contains the truth [-].
    coverage_ellipse : same for the input-ellipse-bound interval [-].
    n_trials : int
    """

    truth_enu_m: np.ndarray
    predicted_sigma_m: np.ndarray
    empirical_sigma_m: np.ndarray
    bias_m: np.ndarray
    coverage_gaussian: np.ndarray
    coverage_ellipse: np.ndarray
    n_trials: int

    @property
    def sigma_ratio(self) -> np.ndarray:
        """predicted / empirical σ, shape (P, 3) [-]."""
        return self.predicted_sigma_m / self.empirical_sigma_m


def simulate_stereo_observations(rig, point_enu_m, n_trials, *, pixel_sigma_px, heading_sigma_deg, tilt_sigma_deg, rng):
    """Noisy pixels of one point in both cameras under random mount errors.

    Returns
    -------
    pix_a, pix_b : ndarray of shape (M, 2)
        Observed pixels (trials where the point leaves either field of view are dropped) [px].
    """
    rng = np.random.default_rng(rng)
    p = np.asarray(point_enu_m, dtype=float)
    n = int(n_trials)
    out = []
    for cam, pos in ((rig.camera_a, rig.position_a_enu_m), (rig.camera_b, rig.position_b_enu_m)):
        q = np.tile(ch.camera_params(cam), (n, 1))
        q[:, 3] += rng.normal(0.0, heading_sigma_deg, n) if heading_sigma_deg > 0 else 0.0
        if tilt_sigma_deg > 0:
            q[:, 4:6] += rng.normal(0.0, tilt_sigma_deg, (n, 2))
        pix, valid = ch.project_rows(cam, np.tile(p - np.asarray(pos), (n, 1)), q)
        pix[~valid] = np.nan
        out.append(pix)
    pa = out[0] + rng.normal(0.0, pixel_sigma_px, (n, 2))
    pb = out[1] + rng.normal(0.0, pixel_sigma_px, (n, 2))
    ok = np.all(np.isfinite(pa), axis=1) & np.all(np.isfinite(pb), axis=1)
    # Keep only pixels that are still inside both image circles after noise.
    for cam, pix in ((rig.camera_a, pa), (rig.camera_b, pb)):
        c = getattr(cam, "camera", cam)
        r = np.hypot(pix[:, 0] - c.lens.cx, pix[:, 1] - c.lens.cy)
        ok &= r < c.lens.radius_px
    return pa[ok], pb[ok]


def validate_stereo(
    rig,
    points_enu_m,
    *,
    pixel_sigma_px: float,
    heading_sigma_deg: float,
    tilt_sigma_deg: float,
    n_trials: int = 1000,
    rng=None,
    ellipse_intervals: bool = True,
) -> StereoValidation:
    """Monte Carlo validation of :func:`chain.stereo_uncertainty` at several true points.

    Parameters
    ----------
    rig : chain.StereoRig
        Nominal cameras and positions.
    points_enu_m : array_like of shape (P, 3)
        True cloud points [m].
    pixel_sigma_px, heading_sigma_deg, tilt_sigma_deg : float
        1σ of pixel noise [px], heading [deg] and tilt per component [deg]; > 0 for at least one.
    n_trials : int
        Trials per point.
    rng : numpy.random.Generator or int, optional
    ellipse_intervals : bool
        Also compute the input-ellipse-bound intervals (slower: one camera per trial).
    """
    ps = float(check_sigma("pixel_sigma_px", pixel_sigma_px, allow_zero=True))
    hs = float(check_sigma("heading_sigma_deg", heading_sigma_deg, allow_zero=True))
    ts = float(check_sigma("tilt_sigma_deg", tilt_sigma_deg, allow_zero=True))
    if ps == hs == ts == 0:
        raise InputError("pixel_sigma_px, heading_sigma_deg, tilt_sigma_deg: at least one must be > 0")
    rng = np.random.default_rng(rng)
    pts = np.atleast_2d(np.asarray(points_enu_m, dtype=float))
    cov_m = ch.mount_covariance(hs, ts)
    pred, emp, bias, cg, ce = [], [], [], [], []
    for p in pts:
        pa0, pb0, valid = rig.project(p[None])
        if not valid[0]:
            raise InputError(f"points_enu_m: point {p.tolist()} is outside a camera's field of view")
        pr = ch.stereo_uncertainty(rig, pa0, pb0, pixel_sigma_px=ps, cov_cal_a=cov_m, cov_cal_b=cov_m, intervals=False)
        pa, pb = simulate_stereo_observations(
            rig, p, n_trials, pixel_sigma_px=ps, heading_sigma_deg=hs, tilt_sigma_deg=ts, rng=rng
        )
        res = ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=ps, cov_cal_a=cov_m, cov_cal_b=cov_m,
                                    intervals=ellipse_intervals)
        est, s = res.value, res.sigma
        pred.append(pr.sigma[0])
        emp.append(est.std(axis=0, ddof=1))
        bias.append(est.mean(axis=0) - p)
        cg.append(np.mean(np.abs(est - p) <= Z95 * s, axis=0))
        if ellipse_intervals:
            ce.append(np.mean((res.ci95_lo <= p) & (p <= res.ci95_hi), axis=0))
        else:
            ce.append(np.full(3, np.nan))
    return StereoValidation(pts, np.array(pred), np.array(emp), np.array(bias), np.array(cg), np.array(ce), int(n_trials))
