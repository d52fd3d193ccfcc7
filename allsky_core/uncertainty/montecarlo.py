"""Monte Carlo check of the first-order predictions: simulate, estimate, compare σ and coverage.

For a two-camera rig and true cloud points, each trial draws the true mount
errors of both cameras (heading, tilt east, tilt north), projects the point
through the true (perturbed) cameras, adds Gaussian pixel noise, and
estimates the point with the *nominal* cameras (what a field team believes).
The empirical σ of the estimates is compared with the first-order σ of
:func:`chain.stereo_uncertainty`, and the 95 % intervals (computed at each
trial's own estimate, as an estimator would) are checked for coverage.

Estimates the estimator would reject (rays that meet behind a camera: the
parallax changed sign) are dropped, as :mod:`allsky_core.geometry.cloudbase_two`
does. A cloud base ∝ 1/parallax is heavy-tailed: its sample σ is dominated by
a few far trials and is unstable from one run to the next (with a Gaussian
parallax its variance does not exist), so a robust spread (half the central
68.27 % interval, :func:`allsky_core.uncertainty.nonlinear.robust_sigma`) is
reported beside it. With ``propagation="sampled"`` or ``"auto"`` the
non-linear propagation of :func:`chain.stereo_uncertainty` is validated too:
its robust σ and sample σ at the true point, and the coverage of its
intervals at each trial's estimate.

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
    empirical_robust_sigma_m : half the central 68.27 % interval of the estimates [m].
    n_valid : ndarray of shape (P,), trials whose estimate the estimator accepts.
    propagation : str, the non-linear propagation validated (``"first_order"``: none).
    predicted_robust_sigma_m : σ of that propagation at the true point (its robust σ on sampled rows) [m].
    predicted_sample_sigma_m : its sample σ at the true point (NaN on first-order rows) [m].
    coverage_propagation : coverage of its intervals at each trial's estimate [-].
    sampled_share : share of the trials whose interval was sampled (``"auto"``) [-], shape (P,).
    """

    truth_enu_m: np.ndarray
    predicted_sigma_m: np.ndarray
    empirical_sigma_m: np.ndarray
    bias_m: np.ndarray
    coverage_gaussian: np.ndarray
    coverage_ellipse: np.ndarray
    n_trials: int
    empirical_robust_sigma_m: np.ndarray | None = None
    n_valid: np.ndarray | None = None
    propagation: str = "first_order"
    predicted_robust_sigma_m: np.ndarray | None = None
    predicted_sample_sigma_m: np.ndarray | None = None
    coverage_propagation: np.ndarray | None = None
    sampled_share: np.ndarray | None = None

    @property
    def sigma_ratio(self) -> np.ndarray:
        """predicted / empirical σ, shape (P, 3) [-]."""
        return self.predicted_sigma_m / self.empirical_sigma_m

    @property
    def robust_ratio(self) -> np.ndarray:
        """first-order σ / empirical robust σ, shape (P, 3) [-]."""
        return self.predicted_sigma_m / self.empirical_robust_sigma_m

    @property
    def propagation_robust_ratio(self) -> np.ndarray:
        """robust σ of the validated propagation / empirical robust σ, shape (P, 3) [-]."""
        return self.predicted_robust_sigma_m / self.empirical_robust_sigma_m

    @property
    def propagation_sample_ratio(self) -> np.ndarray:
        """sample σ of the validated propagation / empirical sample σ, shape (P, 3) [-] (noisy: heavy tails)."""
        return self.predicted_sample_sigma_m / self.empirical_sigma_m


def simulate_stereo_observations(rig, point_enu_m, n_trials, *, pixel_sigma_px, heading_sigma_deg, tilt_sigma_deg, rng,
                                 gps_sigma_m=(0.0, 0.0)):
    """Noisy pixels of one point in both cameras under random mount errors (and station-position errors).

    ``gps_sigma_m`` = (horizontal per component, vertical) 1σ of each station's true
    position about the surveyed one [m]: the pixels are those of the true stations.

    Returns
    -------
    pix_a, pix_b : ndarray of shape (M, 2)
        Observed pixels (trials where the point leaves either field of view are dropped) [px].
    """
    rng = np.random.default_rng(rng)
    p = np.asarray(point_enu_m, dtype=float)
    n = int(n_trials)
    gh, gv = (float(v) for v in check_sigma("gps_sigma_m", np.broadcast_to(gps_sigma_m, (2,)), allow_zero=True))
    out = []
    for cam, pos in ((rig.camera_a, rig.position_a_enu_m), (rig.camera_b, rig.position_b_enu_m)):
        q = np.tile(ch.camera_params(cam), (n, 1))
        q[:, 3] += rng.normal(0.0, heading_sigma_deg, n) if heading_sigma_deg > 0 else 0.0
        if tilt_sigma_deg > 0:
            q[:, 4:6] += rng.normal(0.0, tilt_sigma_deg, (n, 2))
        true_pos = np.tile(np.asarray(pos), (n, 1))
        if gh > 0 or gv > 0:
            true_pos = true_pos + rng.normal(0.0, 1.0, (n, 3)) * [gh, gh, gv]
        pix, valid = ch.project_rows(cam, p - true_pos, q)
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
    propagation: str = "first_order",
    n_samples_truth: int = 4000,
    n_samples_trial: int = 200,
    gps_sigma_m=(0.0, 0.0),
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
    propagation : {"first_order", "sampled", "auto"}
        Also validate this propagation of :func:`chain.stereo_uncertainty`.
    n_samples_truth, n_samples_trial : int
        Samples of the sampled propagation at the true point (predicted σ) and at
        each trial's estimate (intervals).
    gps_sigma_m : pair of float
        Station-position error, 1σ (horizontal per component, vertical) [m]; simulated and
        propagated (:func:`chain.gps_covariance`).
    """
    ps = float(check_sigma("pixel_sigma_px", pixel_sigma_px, allow_zero=True))
    hs = float(check_sigma("heading_sigma_deg", heading_sigma_deg, allow_zero=True))
    ts = float(check_sigma("tilt_sigma_deg", tilt_sigma_deg, allow_zero=True))
    gh, gv = (float(v) for v in check_sigma("gps_sigma_m", np.broadcast_to(gps_sigma_m, (2,)), allow_zero=True))
    if ps == hs == ts == gh == gv == 0:
        raise InputError("pixel_sigma_px, heading_sigma_deg, tilt_sigma_deg, gps_sigma_m: at least one must be > 0")
    rng = np.random.default_rng(rng)
    pts = np.atleast_2d(np.asarray(points_enu_m, dtype=float))
    cov_m = ch.mount_covariance(hs, ts)
    if propagation not in ("first_order", "sampled", "auto"):
        raise InputError(f"propagation: expected 'first_order', 'sampled' or 'auto', got {propagation!r}")
    from allsky_core.uncertainty.nonlinear import robust_sigma

    # Separate stream for the sampled propagation: the simulated trials do not depend on `propagation`.
    rng_prop = np.random.default_rng(rng.integers(2**63))
    pred, emp, rob, bias, cg, ce, nv = [], [], [], [], [], [], []
    prs, pss, cp, share = [], [], [], []
    kw = dict(pixel_sigma_px=ps, cov_cal_a=cov_m, cov_cal_b=cov_m)
    if gh > 0 or gv > 0:
        kw.update(cov_position_a=ch.gps_covariance(gh, gv), cov_position_b=ch.gps_covariance(gh, gv))
    for p in pts:
        pa0, pb0, valid = rig.project(p[None])
        if not valid[0]:
            raise InputError(f"points_enu_m: point {p.tolist()} is outside a camera's field of view")
        pr = ch.stereo_uncertainty(rig, pa0, pb0, intervals=False, **kw)
        pa, pb = simulate_stereo_observations(
            rig, p, n_trials, pixel_sigma_px=ps, heading_sigma_deg=hs, tilt_sigma_deg=ts, rng=rng, gps_sigma_m=(gh, gv)
        )
        # The estimator's rule: rays must meet in front of both cameras.
        keep = np.all(np.isfinite(ch.stereo_points(rig, rig.nominal_inputs(pa, pb), front_only=True)), axis=1)
        pa, pb = pa[keep], pb[keep]
        res = ch.stereo_uncertainty(rig, pa, pb, intervals=ellipse_intervals, **kw)
        est, s = res.value, res.sigma
        pred.append(pr.sigma[0])
        emp.append(est.std(axis=0, ddof=1))
        rob.append(robust_sigma(est, axis=0))
        nv.append(est.shape[0])
        bias.append(est.mean(axis=0) - p)
        cg.append(np.mean(np.abs(est - p) <= Z95 * s, axis=0))
        if ellipse_intervals:
            ce.append(np.mean((res.ci95_lo <= p) & (p <= res.ci95_hi), axis=0))
        else:
            ce.append(np.full(3, np.nan))
        if propagation != "first_order":
            t = ch.stereo_uncertainty(rig, pa0, pb0, intervals=False, propagation=propagation,
                                      n_samples=n_samples_truth, rng=rng_prop, **kw)
            prs.append(t.robust_sigma[0])
            pss.append(t.sample_sigma[0])
            r = ch.stereo_uncertainty(rig, pa, pb, intervals=ellipse_intervals, propagation=propagation,
                                      n_samples=n_samples_trial, rng=rng_prop, sample_common=False, **kw)
            cp.append(np.mean((r.ci95_lo <= p) & (p <= r.ci95_hi), axis=0))
            share.append(np.mean(r.method == "sampled"))
    extra = {}
    if propagation != "first_order":
        extra = dict(predicted_robust_sigma_m=np.array(prs), predicted_sample_sigma_m=np.array(pss),
                     coverage_propagation=np.array(cp), sampled_share=np.array(share))
    return StereoValidation(pts, np.array(pred), np.array(emp), np.array(bias), np.array(cg), np.array(ce),
                            int(n_trials), np.array(rob), np.array(nv), propagation, **extra)
