"""Cloud base from two cameras (``cldbase2``): sparse stereo on the sphere, and the thesis's formula.

Thesis section 2.2.1.2, eq. 2.3 and appendix C compare pixel distances with
an empirical 1.25 factor for the fisheye projection. Here each matched feature
gives two calibrated rays, from stations whose baseline comes from their GPS
positions through pymap3d (``geodetic2enu``, WGS-84; the thesis used a
haversine distance). Matches pass Lowe's ratio test and the epipolar constraint
on the sphere: the rays r1, r2 and the baseline b are coplanar,
``r1 · (b × r2) = 0``; the residual angle of r1 out of the epipolar plane is

    e = |r1 · (b̂ × r2)| / |b̂ × r2|      [rad],

tested with RANSAC, optionally over a small rotation of camera B (its
calibration's heading or tilt error). Inliers are triangulated by the
least-squares closest point of the two rays, with the miss distance.

Features on a cloud's sides and top lie above its base, so the per-cloud base
is by default the lowest prominent mode of the triangulated heights
(:func:`allsky_core.geometry.results.lower_mode`), not their median; the
median is reported in the diagnostics.

References
----------
Thesis (seed 000), section 2.2.1.2, eq. 2.3, appendix C.
Hartley, R. and Zisserman, A. (2004). Multiple View Geometry in Computer Vision,
2nd ed., ch. 9 and 12. doi:10.1017/CBO9780511811685
Fischler, M. A. and Bolles, R. C. (1981). Random sample consensus. CACM 24(6),
381-395. doi:10.1145/358669.358692
"""

from __future__ import annotations

import math

import numpy as np

from allsky_core.errors import DegenerateGeometryError, NoDetectionError, NoOverlapError
from allsky_core.geometry._common import (
    baseline_enu,
    check_views,
    label_clouds,
    labels_at,
    mask_or_segment,
    representative_pixel,
    robust_location,
    as_position,
)
from allsky_core.geometry.features import refine_matches_lk, sift_matches
from allsky_core.geometry.results import CloudBaseResult, aggregate
from allsky_core.geometry.triangulate import triangulate_rays

__all__ = [
    "epipolar_residual_rad",
    "ransac_epipolar",
    "triangulate_matches",
    "cloud_base_stereo_sparse",
    "thesis_cldbase2",
]


def _rodrigues(omega):
    w = np.asarray(omega, float)
    t = np.linalg.norm(w)
    if t < 1e-15:
        return np.eye(3)
    k = w / t
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(t) * kx + (1 - math.cos(t)) * kx @ kx


def epipolar_residual_rad(rays_a, rays_b, baseline_m):
    """Angle of each ray of A out of its epipolar plane (spanned by b and the ray of B) [rad].

    Parameters
    ----------
    rays_a, rays_b : array_like of shape (N, 3)
        ENU directions from station A and station B [-].
    baseline_m : array_like of shape (3,)
        Vector from A to B in ENU [m].
    """
    b = np.asarray(baseline_m, float)
    b = b / np.linalg.norm(b)
    ra = np.asarray(rays_a, float)
    rb = np.asarray(rays_b, float)
    ra = ra / np.linalg.norm(ra, axis=-1, keepdims=True)
    n = np.cross(b, rb)
    nn = np.linalg.norm(n, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.arcsin(np.clip(np.abs(np.sum(ra * n, axis=-1)) / nn, 0, 1))


def _signed_residual(ra, rb, bu):
    n = np.cross(bu, rb)
    return np.sum(ra * n, axis=-1) / np.linalg.norm(n, axis=-1)


def _solve_rotation(ra, rb, bu, iters=3):
    # Gauss-Newton on r_a · (b × R(ω) r_b) / |b × R r_b| = 0, linear in ω to first order:
    # d/dω [r_a · (b × (ω × r_b))] = (b·r_b) r_a - (r_a·r_b) b.
    omega = np.zeros(3)
    for _ in range(iters):
        rbr = rb @ _rodrigues(omega).T
        e = _signed_residual(ra, rbr, bu)
        nn = np.linalg.norm(np.cross(bu, rbr), axis=-1)
        jac = ((rbr @ bu)[:, None] * ra - np.sum(ra * rbr, axis=-1)[:, None] * bu) / nn[:, None]
        step, *_ = np.linalg.lstsq(jac, -e, rcond=None)
        omega = omega + step
    return omega


def ransac_epipolar(rays_a, rays_b, baseline_m, threshold_rad, *, refine_rotation=False,
                    iterations: int = 300, max_rotation_deg: float = 3.0, seed: int = 0):
    """Inliers of the spherical epipolar constraint, optionally with a rotation of B.

    Parameters
    ----------
    rays_a, rays_b : array_like of shape (N, 3)
        Matched ENU directions [-].
    baseline_m : array_like of shape (3,)
        A to B [m].
    threshold_rad : float or array_like of shape (N,)
        Largest accepted epipolar residual [rad].
    refine_rotation : bool
        Estimate a rotation ω of camera B (minimal samples of 3 matches,
        RANSAC, Gauss-Newton on the inliers); rejected if larger than
        ``max_rotation_deg``.
    iterations : int
        RANSAC samples [-].
    seed : int
        Random seed.

    Returns
    -------
    inliers : ndarray of bool, shape (N,)
    omega_rad : ndarray of shape (3,)
        Rotation vector applied to B's rays (zero unless ``refine_rotation``) [rad].
    residual_rad : ndarray of shape (N,)
        Epipolar residuals after the rotation [rad].
    """
    ra = np.asarray(rays_a, float)
    rb = np.asarray(rays_b, float)
    bu = np.asarray(baseline_m, float) / np.linalg.norm(baseline_m)
    thr = np.broadcast_to(np.asarray(threshold_rad, float), (ra.shape[0],))
    res0 = epipolar_residual_rad(ra, rb, bu)
    best_in = res0 < thr
    best_w = np.zeros(3)
    n = ra.shape[0]
    if refine_rotation and n >= 6:
        rng = np.random.default_rng(seed)
        lim = math.radians(max_rotation_deg)
        for _ in range(iterations):
            idx = rng.choice(n, 3, replace=False)
            w = _solve_rotation(ra[idx], rb[idx], bu, iters=2)
            if not np.all(np.isfinite(w)) or np.linalg.norm(w) > lim:
                continue
            inl = epipolar_residual_rad(ra, rb @ _rodrigues(w).T, bu) < thr
            if inl.sum() > best_in.sum():
                best_in, best_w = inl, w
        if best_in.sum() >= 6:
            w = _solve_rotation(ra[best_in], rb[best_in], bu, iters=4)
            if np.all(np.isfinite(w)) and np.linalg.norm(w) <= lim:
                inl = epipolar_residual_rad(ra, rb @ _rodrigues(w).T, bu) < thr
                if inl.sum() >= best_in.sum() * 0.9:
                    best_in, best_w = inl, w
    res = epipolar_residual_rad(ra, rb @ _rodrigues(best_w).T, bu)
    return best_in, best_w, res


def _angle_per_px(camera, directions_enu):
    """Larger of the radial and tangential angle subtended by one pixel [rad/px]."""
    from allsky_core.lens import dradius_dtheta

    cam_dirs = np.asarray(directions_enu, float) @ camera.mount.rotation
    theta = np.arccos(np.clip(cam_dirs[..., 2], -1, 1))
    lens = camera.lens
    drdt = dradius_dtheta(lens.projection, theta, lens.f_px, lens.k)
    with np.errstate(invalid="ignore", divide="ignore"):
        r_over_sin = np.where(theta > 1e-6, lens.radius(theta) / np.sin(theta), drdt)
    return 1.0 / np.minimum(drdt, r_over_sin)


def triangulate_matches(pixels_a, pixels_b, camera_a, camera_b, station_enu_a, station_enu_b):
    """Triangulate matched pixels of two calibrated cameras.

    Returns
    -------
    points_enu_m : ndarray (N, 3)
        Closest points [m] (NaN for pixels outside a view).
    miss_m : ndarray (N,)
        Half the shortest distance between the two rays [m].
    angle_rad : ndarray (N,)
        Angle between the rays at the point (triangulation angle) [rad].
    """
    da, va = camera_a.unproject(pixels_a)
    db, vb = camera_b.unproject(pixels_b)
    ok = va & vb
    pts = np.full((len(ok), 3), np.nan)
    miss = np.full(len(ok), np.nan)
    ang = np.full(len(ok), np.nan)
    if np.any(ok):
        ang[ok] = np.arccos(np.clip(np.sum(da[ok] * db[ok], axis=-1), -1, 1))
        good = ok & (ang > 1e-6)
        pts[good], miss[good] = triangulate_rays(
            np.array([station_enu_a, station_enu_b], float), np.stack([da[good], db[good]]))
    return pts, miss, ang


def cloud_base_stereo_sparse(
    image_a,
    image_b,
    calibration_a,
    calibration_b,
    position_a,
    position_b,
    *,
    stations=("A", "B"),
    mask_a=None,
    mask_b=None,
    segmentation: str = "hyta",
    ratio: float = 0.8,
    epipolar_threshold_px: float = 1.5,
    refine_rotation: bool = False,
    subpixel: bool = True,
    base_statistic: str = "lower_mode",
    base_quantile: float = 0.25,
    max_zenith_deg: float = 80.0,
    min_angle_deg: float = 2.0,
    min_pixels: int = 20,
    min_points: int = 3,
    seed: int = 0,
    utc=None,
    sun_exclusion_deg: float = 20.0,
) -> CloudBaseResult:
    """Cloud-base altitude by sparse stereo between two calibrated all-sky cameras.

    Parameters
    ----------
    image_a, image_b : ndarray, shape (H, W, 3)
        Simultaneous sRGB images of stations A and B [DN].
    calibration_a, calibration_b : Calibration or Camera
        Their cameras.
    position_a, position_b : mapping or sequence
        GPS positions (latitude_deg, longitude_deg, altitude_m) [deg, deg, m].
    stations : tuple of str
        Station names for the labels.
    mask_a, mask_b : ndarray of bool, optional
        Cloud pixels; by default :func:`allsky_core.cloudiness.segment`.
    segmentation : str
        Segmentation method when a mask is not given.
    ratio : float
        Lowe's ratio [-].
    epipolar_threshold_px : float
        Largest epipolar residual, in pixels of image A at the feature [px].
    refine_rotation : bool
        Estimate a small rotation of camera B in the RANSAC (calibration errors).
    subpixel : bool
        Refine B's match positions by Lucas-Kanade.
    base_statistic : str
        ``"lower_mode"`` (default: the lowest prominent mode of the
        triangulated heights, see :func:`allsky_core.geometry.results.lower_mode`),
        ``"quantile"`` (a low quantile) or ``"median"``.
    base_quantile : float
        Quantile for ``"quantile"`` [-].
    max_zenith_deg : float
        Features farther from the zenith in either image are ignored [deg].
    min_angle_deg : float
        Smallest triangulation angle (rays close to parallel, near the
        baseline's direction, are ill-conditioned) [deg].
    min_pixels, min_points : int
        Smallest cloud region [px] and fewest triangulated points per estimate [-].
    seed : int
        RANSAC seed.
    utc : str, optional
        Time of the (first) image, ISO 8601 UTC; when given, the circumsolar
        disc of ``sun_exclusion_deg`` is removed from the cloud masks (glare
        segments as cloud but has no parallax).
    sun_exclusion_deg : float
        Radius of that disc [deg].

    Returns
    -------
    CloudBaseResult
        ``method="stereo_sparse"``; ``residuals`` are the miss distances [m];
        per cloud diagnostics include the median of the heights, the
        median miss distance and the epipolar residuals.

    Raises
    ------
    DegenerateGeometryError
        Zero baseline.
    ImageShapeError
        An image does not match its calibration.
    NoDetectionError
        No cloud, no features, or too few geometrically consistent matches.
    NoOverlapError
        Matches exist but none triangulates in front of both cameras.
    """
    (cam_a, cam_b), (ia, ib) = check_views((image_a, image_b), (calibration_a, calibration_b), ("image_a", "image_b"))
    b = baseline_enu(position_a, position_b)
    alt0 = as_position(position_a)[2]
    ma = mask_or_segment(mask_a, ia, cam_a, segmentation, max_zenith_deg, utc, position_a, sun_exclusion_deg)
    mb = mask_or_segment(mask_b, ib, cam_b, segmentation, max_zenith_deg, utc, position_b, sun_exclusion_deg)
    labels, n_clouds = label_clouds(ma, min_pixels)
    if n_clouds == 0 or not mb.any():
        raise NoDetectionError(f"image_a/image_b: no cloud region of at least {min_pixels} px in one of the images")
    m = sift_matches(ia, ib, labels > 0, mb, ratio=ratio)
    if subpixel:
        m = refine_matches_lk(ia, ib, m)
    da, va = cam_a.unproject(m.pixels_a)
    db, vb = cam_b.unproject(m.pixels_b)
    cz = math.cos(math.radians(max_zenith_deg))
    ok = va & vb & (da[:, 2] > cz) & (db[:, 2] > cz)
    if ok.sum() < min_points:
        raise NoDetectionError(f"image_a/image_b: {int(ok.sum())} of {len(m)} matches inside {max_zenith_deg:g} deg zenith")
    idx = np.flatnonzero(ok)
    thr = epipolar_threshold_px * _angle_per_px(cam_a, da[idx])
    inl, omega, epi = ransac_epipolar(da[idx], db[idx], b, thr, refine_rotation=refine_rotation, seed=seed)
    rb = db[idx] @ _rodrigues(omega).T
    pts, miss = np.full((idx.size, 3), np.nan), np.full(idx.size, np.nan)
    ang = np.arccos(np.clip(np.sum(da[idx] * rb, axis=-1), -1, 1))
    use = inl & (ang > math.radians(min_angle_deg))
    if use.sum() < min_points:
        raise NoDetectionError(
            f"image_a/image_b: {int(use.sum())} of {len(m)} matches satisfy the epipolar constraint "
            f"within {epipolar_threshold_px:g} px with a triangulation angle > {min_angle_deg:g} deg; "
            f"expected at least {min_points}"
        )
    pts[use], miss[use] = triangulate_rays(np.array([np.zeros(3), b]), np.stack([da[idx][use], rb[use]]))
    # In front of both cameras and above them.
    ta = np.sum(pts * da[idx], axis=-1)
    tb = np.sum((pts - b) * rb, axis=-1)
    front = use & (ta > 0) & (tb > 0) & (pts[:, 2] > 0)
    if front.sum() < min_points:
        raise NoOverlapError(
            f"image_a/image_b: only {int(front.sum())} matched rays meet above both stations; "
            "the views do not share this sky"
        )
    h = pts[front, 2]
    lab_of = labels_at(labels, m.pixels_a[idx][front], cam_a)
    label = f"{stations[0]}+{stations[1]}"
    clouds = []
    kw = dict(statistic=base_statistic, quantile=base_quantile, station_altitude_m=alt0)
    for k in range(1, n_clouds + 1):
        sel = lab_of == k
        if sel.sum() < min_points:
            continue
        med, _ = robust_location(h[sel])
        clouds.append(aggregate(h[sel], cloud=f"{stations[0]}:{k}", pixel=representative_pixel(labels, k),
                                diagnostics={"median_height_m": med, "median_miss_m": float(np.median(miss[front][sel])),
                                             "median_epipolar_rad": float(np.median(epi[front][sel]))}, **kw))
    med, _ = robust_location(h)
    scene = aggregate(h, cloud="scene", pixel=representative_pixel(labels, 1),
                      diagnostics={"median_height_m": med, "median_miss_m": float(np.median(miss[front]))}, **kw)
    return CloudBaseResult(
        method="stereo_sparse",
        scene=scene,
        clouds=tuple(clouds),
        points_enu_m=pts[front],
        residuals=miss[front],
        n_matches=len(m),
        n_inliers=int(front.sum()),
        diagnostics={
            "stations": label,
            "baseline_m": b.tolist(),
            "baseline_length_m": float(np.linalg.norm(b)),
            "rotation_b_deg": np.degrees(omega).tolist(),
            "n_epipolar_inliers": int(inl.sum()),
            "n_keypoints": list(m.n_keypoints),
            "base_statistic": base_statistic,
            "base_quantile": base_quantile,
            "pixels_a": m.pixels_a[idx][front],
            "pixels_b": m.pixels_b[idx][front],
        },
    )


# -- the thesis's formula --------------------------------------------------------------------------


def thesis_cldbase2(pixel_1, pixel_2, baseline_m: float, inclination_deg, factor: float = 1.25):
    """The thesis's two-camera cloud base, appendix C ``cldbase2``, ported as written.

    ``ht = 1.25 rp / tan(i)`` is the "height in pixels" of the common point
    (``rp`` its pixel distance from the image centre, ``i`` its inclination;
    1.25 is the empirical fisheye factor of section 3.1.2.2), and eq. 2.3 gives
    ``cb = ht * act_len / dd`` with ``dd`` the pixel distance between the two
    points in the two (same-size) images.

    Parameters
    ----------
    pixel_1, pixel_2 : sequence of float
        (u, v) of the common point in image 1 and image 2 [px], 0-based.
    baseline_m : float
        ``act_len``, the distance between the cameras [m].
    inclination_deg : ndarray of shape (H, W)
        Inclination map ``inc_ang`` of the (same-size) images [deg].
    factor : float
        The empirical fisheye factor [-].

    Returns
    -------
    (cb1, cb2) : tuple of float
        Cloud base from image 1 and from image 2 [m] above the cameras.

    Raises
    ------
    DegenerateGeometryError
        Zero baseline, identical pixels (no disparity) or a point at the
        zenith (tan i = 0).
    """
    from allsky_core.geometry.cloudbase_one import _matlab_lookup

    if not (np.isfinite(baseline_m) and baseline_m > 0):
        raise DegenerateGeometryError(f"baseline_m: expected a positive distance between the cameras, got {baseline_m!r}")
    inc = np.asarray(inclination_deg, float)
    res = inc.shape
    (u1, v1), (u2, v2) = pixel_1, pixel_2
    px1, py1, px2, py2 = u1 + 1, v1 + 1, u2 + 1, v2 + 1
    i1 = _matlab_lookup(inc, u1, v1)
    i2 = _matlab_lookup(inc, u2, v2)
    rp1 = math.hypot(px1 - res[1] / 2, py1 - res[0] / 2)
    rp2 = math.hypot(px2 - res[1] / 2, py2 - res[0] / 2)
    if math.tan(math.radians(i1)) == 0 or math.tan(math.radians(i2)) == 0:
        raise DegenerateGeometryError("pixel_1/pixel_2: a point at inclination 0 (tan i = 0)")
    ht1 = factor * rp1 / math.tan(math.radians(i1))
    ht2 = factor * rp2 / math.tan(math.radians(i2))
    dd = math.hypot(px1 - px2, py1 - py2)
    if dd == 0:
        raise DegenerateGeometryError("pixel_2: same pixel as pixel_1; no disparity")
    return ht1 * baseline_m / dd, ht2 * baseline_m / dd
