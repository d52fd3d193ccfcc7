"""A station's heading from a partner station's view of the same clouds.

The sun gives a camera its heading (:mod:`allsky_core.calibration.sun`); when a
cloud hides it, the fallback is the mount's compass reading (thesis section
3.1.1: +-1 deg), and a few degrees of heading error reach every triangulated
cloud (on the demo scene, a 3 deg compass error puts the two-camera cloud
positions 15 % of their range off). A second station that sees the sun has a
good heading, and both see the same clouds: their rays to any cloud point meet,
so each pair of corresponding rays and the baseline (from the GPS positions)
lie in one plane, the epipolar plane on the sphere. A wrong heading of B turns
B's rays about the vertical and out of those planes.

:func:`heading_from_partner` matches the two views on horizontal planes through
each cloud (:func:`allsky_core.geometry.cloudbase_two.rectified_matches`, the
sparse stereo's matcher: outline corners tracked by Lucas-Kanade on images
reprojected onto the plane), finds the turn of B about the vertical that puts
most matches back in their epipolar planes (a grid search over the turn, then
least squares on the inliers), turns B's camera by it and matches again with
the turned camera. Outline tracks measure only the part of a turn normal to
each outline, so one round recovers most of the turn but not all of it; the
rounds repeat until the turn is below ``tolerance_deg``.

Measured (``bench/bench_partner_heading.py``: the geometry benchmark's 256 px, 16 spp noisy
renders of the default cumulus, 10 cloud sets of three, four projections; B's heading started
3 deg and -2 deg off; A's camera exact, so the figures are the step's own): |error| median
0.097 deg [0.073, 0.122] and largest 0.49 deg on surface clouds, 0.129 deg [0.112, 0.150] and
0.48 deg on volume clouds; no failure in 160 cases; the truth within 1.96 sigma in 78 of 80 and
80 of 80 cases (median sigma 0.20 and 0.25 deg). On the undercut clouds (``base_rounding`` 1):
0.089 and 0.094 deg, 160 of 160 within 1.96 sigma. About 1-2 s per heading on two cores. On
the demo scene (512 px; B mounted 3 deg turned, its sun behind a cloud) B reads 2.87 deg,
0.13 deg off, where the compass gave 0 deg. With few clouds the per-cloud turns disagree and
the sigma grows with them (``test_pair``, two clouds at 192 px: 0.46 deg off, sigma 0.53).

The tilt stays the horizon's: the whole camera (tilt included, which the
horizon measured in the image's axes) is turned about the vertical, as a
compass heading is applied (:func:`allsky_core.calibration.auto.auto_calibrate`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from allsky_core.calibration.model import (
    angles_from_rotation,
    mount_from_angles,
    rotate_about_vertical,
    rotate_tilt_covariance,
    tilt_vector_from_mount,
)
from allsky_core.camera import Camera
from allsky_core.errors import InputError, NoDetectionError

#: Fewest epipolar inliers for a heading [-].
MIN_MATCHES = 20

#: Fewest cloud regions with inliers for a heading [-]. The inliers of one cloud's outline
#: constrain the turn only across that outline.
MIN_CLOUDS = 2

#: Accepted epipolar residual, in pixels of the partner's image at the match [px].
EPIPOLAR_THRESHOLD_PX = 2.0

#: Grid step of the first search of the turn [deg].
SEARCH_STEP_DEG = 0.05


def _turned_residual(ra, rb, bu, angles_deg):
    """Signed epipolar residuals [rad] of B's rays turned by each of ``angles_deg``: shape (K, N)."""
    angles = np.radians(np.atleast_1d(np.asarray(angles_deg, float)))[:, None]
    c, s = np.cos(angles), np.sin(angles)
    x = c * rb[:, 0] + s * rb[:, 1]
    y = -s * rb[:, 0] + c * rb[:, 1]
    z = np.broadcast_to(rb[:, 2], x.shape)
    # n = bu x r_b (normal of the epipolar plane), residual = asin(r_a . n / |n|)
    nx = bu[1] * z - bu[2] * y
    ny = bu[2] * x - bu[0] * z
    nz = bu[0] * y - bu[1] * x
    nn = np.sqrt(nx * nx + ny * ny + nz * nz)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.arcsin(np.clip((ra[:, 0] * nx + ra[:, 1] * ny + ra[:, 2] * nz) / nn, -1.0, 1.0))


def fit_turn(rays_a, rays_b, baseline_m, threshold_rad, *, max_turn_deg: float = 10.0,
             step_deg: float = SEARCH_STEP_DEG) -> tuple[float, float, np.ndarray, np.ndarray]:
    """The turn of B's rays about the vertical that best satisfies the spherical epipolar constraint.

    Parameters
    ----------
    rays_a, rays_b : array_like of shape (N, 3)
        Matched unit ENU directions from station A and from station B [-].
    baseline_m : array_like of shape (3,)
        A to B [m].
    threshold_rad : float or array_like of shape (N,)
        Largest epipolar residual of an inlier [rad].
    max_turn_deg : float
        The search covers turns within +-this [deg].
    step_deg : float
        Grid step of the search [deg].

    Returns
    -------
    turn_deg : float
        Add to B's azimuths (and heading) [deg].
    sigma_deg : float
        Its standard error from the least squares on the inliers (residual scale times
        ``(J^T J)^-1/2``), each match taken as independent [deg].
    inliers : ndarray of bool, shape (N,)
    residual_rad : ndarray of shape (N,)
        Signed residuals after the turn [rad].
    """
    ra = np.asarray(rays_a, float)
    rb = np.asarray(rays_b, float)
    b = np.asarray(baseline_m, float)
    bu = b / np.linalg.norm(b)
    thr = np.broadcast_to(np.asarray(threshold_rad, float), (ra.shape[0],))
    grid = np.arange(-max_turn_deg, max_turn_deg + 0.5 * step_deg, step_deg)
    res = np.abs(_turned_residual(ra, rb, bu, grid))
    # MSAC: the smallest sum of squared residuals over their thresholds, each capped at 1 (an outlier).
    cost = np.sum(np.minimum(res / thr, 1.0) ** 2, axis=1)
    turn = float(grid[int(np.argmin(cost))])
    inl = np.abs(_turned_residual(ra, rb, bu, turn)[0]) < thr
    sigma = math.inf
    for _ in range(5):
        if inl.sum() < 2:
            break
        # Gauss-Newton on the inliers, derivative by central differences (the residual is smooth).
        h = 1e-3
        e = _turned_residual(ra[inl], rb[inl], bu, [turn, turn - h, turn + h])
        jac = (e[2] - e[1]) / (2 * h)
        jj = float(jac @ jac)
        if jj <= 0:
            break
        step = -float(jac @ e[0]) / jj
        turn += step
        e0 = _turned_residual(ra[inl], rb[inl], bu, turn)[0]
        dof = max(int(inl.sum()) - 1, 1)
        sigma = math.sqrt(float(e0 @ e0) / dof / jj)
        new = np.abs(_turned_residual(ra, rb, bu, turn)[0]) < thr
        if abs(step) < 1e-4 and np.array_equal(new, inl):
            break
        inl = new
    return turn, sigma, inl, _turned_residual(ra, rb, bu, turn)[0]


@dataclasses.dataclass(frozen=True)
class PartnerHeading:
    """Result of :func:`heading_from_partner`.

    Attributes
    ----------
    calibration : Calibration or Camera
        The input calibration with the camera turned about the vertical, its heading's
        covariance replaced (a Calibration), ``heading_source`` in its diagnostics.
    heading_deg : float
        The new heading [deg].
    turn_deg : float
        Its change from the input heading [deg].
    sigma_deg : float
        1-sigma of the new heading: the turn's (:attr:`sigma_turn_deg`) and the partner's
        heading sigma, in quadrature [deg].
    sigma_turn_deg : float
        1-sigma of the turn alone: the larger of the least-squares error (inflated for
        correlated matches along an outline, :data:`MATCHES_PER_INDEPENDENT`) and the
        clouds' weighted mean's error, scaled by their Birge ratio when the per-cloud turns
        scatter more than their own sigmas [deg].
    diagnostics : dict
        Matches and inliers per round, the per-cloud turns, the rounds' turns.
    """

    calibration: object
    heading_deg: float
    turn_deg: float
    sigma_deg: float
    sigma_turn_deg: float
    diagnostics: dict


#: Matches along one outline are not independent (neighbouring corners share pixels and the
#: outline's own error): the least-squares sigma is multiplied by sqrt of this many matches
#: per independent one [-].
MATCHES_PER_INDEPENDENT = 10


def _turned_camera(camera: Camera, turn_deg: float) -> Camera:
    """``camera`` turned about the vertical by ``turn_deg`` (azimuths grow by it)."""
    return Camera(camera.lens, mount_from_angles(*angles_from_rotation(rotate_about_vertical(camera.mount.rotation,
                                                                                             turn_deg))))


def _turned_calibration(calibration, turn_deg: float, sigma_deg: float, source: str):
    """``calibration`` turned about the vertical, with the heading's sigma and its source."""
    from allsky_core.calibration.result import Calibration

    new_cam = _turned_camera(getattr(calibration, "camera", calibration), turn_deg)
    mount = new_cam.mount
    if not isinstance(calibration, Calibration):
        return new_cam
    names = list(calibration.parameter_names)
    params = np.array(calibration.parameters, float)
    cov = np.array(calibration.covariance, float)
    if "heading_deg" in names:
        i = names.index("heading_deg")
        params[i] = mount.heading_deg
        cov[i, :] = 0.0
        cov[:, i] = 0.0
        cov[i, i] = sigma_deg ** 2
        # The tilt vector in ENU turns with the camera.
        if "tilt_east_deg" in names and "tilt_north_deg" in names:
            j, k = names.index("tilt_east_deg"), names.index("tilt_north_deg")
            params[j], params[k] = tilt_vector_from_mount(mount)
            sub = cov[np.ix_([j, k], [j, k])]
            if np.all(np.isfinite(sub)):
                cov[np.ix_([j, k], [j, k])] = rotate_tilt_covariance(sub, turn_deg)
    diag = dict(calibration.diagnostics or {})
    diag["heading_source"] = source
    return dataclasses.replace(calibration, camera=new_cam, parameters=params, covariance=cov, diagnostics=diag)


def heading_from_partner(
    image,
    calibration,
    partner_image,
    partner_calibration,
    position,
    partner_position,
    *,
    mask=None,
    partner_mask=None,
    segmentation: str | None = None,
    utc=None,
    sun_exclusion_deg: float = 20.0,
    partner_heading_sigma_deg: float | None = None,
    partner_name: str = "partner",
    max_zenith_deg: float = 80.0,
    max_turn_deg: float = 10.0,
    epipolar_threshold_px: float = EPIPOLAR_THRESHOLD_PX,
    tolerance_deg: float = 0.02,
    max_rounds: int = 6,
    min_matches: int = MIN_MATCHES,
    min_clouds: int = MIN_CLOUDS,
    min_pixels: int = 20,
) -> PartnerHeading:
    """A station's heading from simultaneous images of the same clouds by a partner station.

    Parameters
    ----------
    image, partner_image : ndarray, shape (H, W, 3)
        Simultaneous sRGB images of this station and of the partner [DN].
    calibration : Calibration or Camera
        This station's calibration; its heading is the starting point (a compass reading)
        and its lens and tilt are kept.
    partner_calibration : Calibration or Camera
        The partner's, with a trusted heading (from the sun).
    position, partner_position : mapping or sequence
        GPS positions (latitude_deg, longitude_deg, altitude_m) [deg, deg, m].
    mask, partner_mask : ndarray of bool, optional
        Cloud pixels; by default segmented (``segmentation``, the geometry estimators'
        default when None) inside ``max_zenith_deg``, less the circumsolar disc when
        ``utc`` is given. This station's is segmented once, with the starting camera: its
        disc (and a camera-aware segmentation's sun angles) are off by the heading error.
    partner_heading_sigma_deg : float, optional
        1-sigma of the partner's heading [deg]; by default from its covariance (0 when it
        has none). Its error passes to this station's heading one to one.
    partner_name : str
        Named in ``heading_source``.
    max_turn_deg : float
        Largest turn searched [deg]; a heading further off than this is not recovered.
    epipolar_threshold_px : float
        Largest epipolar residual of an inlier [px of the partner's image].
    tolerance_deg : float
        Stop when a round's turn is below this [deg].
    max_rounds : int
        Most rounds of matching and fitting [-].
    min_matches, min_clouds : int
        Fewest epipolar inliers and fewest clouds with inliers, in the last round [-].

    Returns
    -------
    PartnerHeading

    Raises
    ------
    ImageShapeError
        An image does not match its calibration.
    DegenerateGeometryError
        The two positions coincide (zero baseline).
    NoDetectionError
        No cloud both stations see, or too few matches in their epipolar planes.
    """
    from allsky_core.geometry import _common as gc
    from allsky_core.geometry.cloudbase_two import _angle_per_px, rectified_matches

    if max_rounds < 1:
        raise InputError(f"max_rounds: expected at least 1, got {max_rounds!r}")
    (cam_b, cam_a), (ib, ia) = gc.check_views((image, partner_image), (calibration, partner_calibration),
                                              ("image", "partner_image"))
    b = gc.baseline_enu(partner_position, position)
    seg = gc.DEFAULT_SEGMENTATION if segmentation is None else segmentation
    ma = gc.mask_or_segment(partner_mask, ia, cam_a, seg, max_zenith_deg, utc, partner_position, sun_exclusion_deg)
    mb = gc.mask_or_segment(mask, ib, cam_b, seg, max_zenith_deg, utc, position, sun_exclusion_deg)
    labels, n_clouds = gc.label_clouds_or_raise(ma, min_pixels, "partner_image")
    if partner_heading_sigma_deg is None:
        try:
            partner_heading_sigma_deg = float(partner_calibration.sigma("heading_deg"))
        except Exception:  # noqa: BLE001 - a plain Camera, or no heading in the covariance
            partner_heading_sigma_deg = 0.0
        if not math.isfinite(partner_heading_sigma_deg):
            partner_heading_sigma_deg = 0.0
    cz = math.cos(math.radians(max_zenith_deg))
    total, rounds, cam = 0.0, [], cam_b
    for _ in range(max_rounds):
        rm = rectified_matches(ia, ib, cam_a, cam, b, labels, mb)
        ok = (rm.rays_a[:, 2] > cz) & (rm.rays_b[:, 2] > cz)
        ra, rb, cloud = rm.rays_a[ok], rm.rays_b[ok], rm.cloud[ok]
        if ra.shape[0] < min_matches:
            raise NoDetectionError(
                f"image/partner_image: {ra.shape[0]} matches inside {max_zenith_deg:g} deg zenith on "
                f"{n_clouds} cloud(s); expected at least {min_matches} for a heading")
        thr = epipolar_threshold_px * _angle_per_px(cam_a, ra)
        turn, sigma_ls, inl, res = fit_turn(ra, rb, b, thr, max_turn_deg=max_turn_deg)
        rounds.append({"turn_deg": turn, "n_matches": int(ra.shape[0]), "n_inliers": int(inl.sum())})
        total += turn
        cam = _turned_camera(cam_b, total)
        if abs(turn) < tolerance_deg:
            break
    # The last round's inliers, turned like the final camera, give the spread between clouds.
    rb_final = rotate_about_vertical(rb.T, turn).T
    per_cloud, sig_cloud = {}, {}
    for k in np.unique(cloud[inl]):
        sel = inl & (cloud == k)
        if sel.sum() >= 3:
            t_k, s_k, _, _ = fit_turn(ra[sel], rb_final[sel], b, thr[sel], max_turn_deg=2.0, step_deg=0.01)
            if math.isfinite(s_k) and s_k > 0:
                per_cloud[int(k)], sig_cloud[int(k)] = t_k, s_k * math.sqrt(MATCHES_PER_INDEPENDENT)
    n_in = int(inl.sum())
    if n_in < min_matches or len(per_cloud) < min_clouds:
        raise NoDetectionError(
            f"image/partner_image: {n_in} epipolar inliers on {len(per_cloud)} cloud(s); expected at least "
            f"{min_matches} on {min_clouds} clouds for a heading from {partner_name}")
    # Each cloud's turn with its own (inflated) sigma: their weighted scatter (the Birge ratio)
    # scales the combined sigma up when the clouds disagree by more than their sigmas say.
    t = np.asarray(list(per_cloud.values()), float)
    w = 1.0 / np.asarray(list(sig_cloud.values()), float) ** 2
    mean = float(np.sum(w * t) / np.sum(w))
    birge = math.sqrt(max(1.0, float(np.sum(w * (t - mean) ** 2)) / (t.size - 1)))
    sigma_between = birge / math.sqrt(float(np.sum(w)))
    sigma_turn = max(sigma_ls * math.sqrt(MATCHES_PER_INDEPENDENT), sigma_between)
    sigma = math.hypot(sigma_turn, partner_heading_sigma_deg)
    source = (f"partner {partner_name} (epipolar fit, {n_in} matches on {len(per_cloud)} clouds, "
              f"turned {total:+.2f} deg in {len(rounds)} rounds)")
    new = _turned_calibration(calibration, total, sigma, source)
    heading = float(getattr(new, "camera", new).mount.heading_deg)
    diag = {"rounds": rounds, "per_cloud_turn_deg": per_cloud, "n_inliers": n_in,
            "per_cloud_sigma_deg": sig_cloud,
            "sigma_least_squares_deg": sigma_ls, "sigma_between_clouds_deg": sigma_between, "birge_ratio": birge,
            "partner_heading_sigma_deg": partner_heading_sigma_deg,
            "residual_rms_rad": float(np.sqrt(np.mean(res[inl] ** 2)))}
    return PartnerHeading(new, heading, total, sigma, sigma_turn, diag)
