"""Cloud base from two cameras (``cldbase2``): sparse stereo on the sphere, and the thesis's formula.

Thesis section 2.2.1.2, eq. 2.3 and appendix C compare pixel distances with
an empirical 1.25 factor for the fisheye projection. Here each matched feature
gives two calibrated rays, from stations whose baseline comes from their GPS
positions through pymap3d (``geodetic2enu``, WGS-84; the thesis used a
haversine distance).

Correspondences (default ``matcher="lk"``, :func:`rectified_matches`). SIFT
descriptors of the fisheye images fail on rendered clouds: the distortion and
the different view directions change a cloud's look between the stations,
and the smooth bases carry little texture (render and sensor noise is not
shared). So each cloud of A is reprojected, in both images, onto one
horizontal plane at a coarse height of that cloud (the maximum overlap of
the two cloud masks over 40 log-spaced planes); there a horizontal surface
at any height looks the same from both stations up to a small shift along
the baseline. Corners of the cloud's grey-level mask outline are seeded in
each view's map and tracked into the other by pyramidal Lucas-Kanade, kept
when the forward-backward error is under 1 map pixel and when tracking again
onto a second plane (every ray of B 3 map pixels further along the baseline)
lands where the first track's rays predict (:func:`plane_check`: a tracker
that does not lock returns a flow near zero, which would put the point on the
chosen plane). Matches are mapped back through the plane to the two stations'
rays (:func:`plane_grid_rays`, the inverse of the reprojection), so the
heights come from the rays, not from the plane (a plane 30 % off moves the
analytic box bases by at most 1.8 % in three projections, 3.7 % in the
stereographic one). ``matcher="sift"`` matches SIFT with Lowe's
ratio test on the same maps; ``matcher="sift_raw"`` is the earlier SIFT on
the fisheye images.

Geometric check: the epipolar constraint on the sphere, the rays r1, r2 and
the baseline b are coplanar, ``r1 · (b × r2) = 0``; the residual angle of r1
out of the epipolar plane is

    e = |r1 · (b̂ × r2)| / |b̂ × r2|      [rad],

tested with RANSAC, optionally over a small rotation of camera B (its
calibration's heading or tilt error). Inliers are triangulated by the
least-squares closest point of the two rays, with the miss distance.

Base per cloud. The far outline of an isolated cloud (outward normal facing
away from both stations) is its base's edge in both views; the near outline
is its sides and top, seen from each station's own side, and triangulates
higher. For 3-D clouds (``cloud_type="3d"``, the default) the base is the
0.2 quantile of the far-outline heights (the visible outline of a rendered
cumulus lies on the rounding of its base edge: the median far-outline height
of the bench clouds is 4.6 % above the base, -1.7 to +11.6 %; the quantile
was chosen on the geometry benchmark's bench clouds, over 0.1-0.3 and the
lower mode and median), for a flat layer (``cloud_type="flat"``) the median
of all outline heights. :func:`cloud_shape` compares near and far outline
heights (``cloud_type="auto"``); its verdict is always in the diagnostics.

Measured on the geometry benchmark (``bench/bench_geometry.py``: 256 px,
16 spp, noise, 500 m baseline, true cameras; 4 projections x 3 cumulus):
raw SIFT ran on 4 of 8 cases and scored 1 of 24 clouds (bench and validation
clouds alike); matched on the plane it runs on all 8 and scores, median /
max |relative error|, bench clouds surface 12/12 0.023/0.063, volume 11/12
0.031/0.078; validation clouds surface 10/12 0.023/0.065, volume 11/12
0.073/0.112 (the fuzzy volume outlines put the 500 m bases 7-11 % high).
On a textured layer with camera B's heading 1 deg off, the outline tracks
recover only part of the rotation (0.8 deg), raw SIFT all of it (1.05 deg),
so ``refine_rotation`` takes it from raw SIFT where there are enough of those
matches. On the benchmark's isolated clouds there are not, and the rotation
from the few outline tracks makes the bases worse (true cameras, bench
clouds: median |relative error| 0.028 -> 0.060): leave it off there.

References
----------
Thesis (seed 000), section 2.2.1.2, eq. 2.3, appendix C.
Hartley, R. and Zisserman, A. (2004). Multiple View Geometry in Computer Vision,
2nd ed., ch. 9 and 12. doi:10.1017/CBO9780511811685
Fischler, M. A. and Bolles, R. C. (1981). Random sample consensus. CACM 24(6),
381-395. doi:10.1145/358669.358692
Collins, R. T. (1996). A space-sweep approach to true multi-image matching.
CVPR 1996, 358-363. doi:10.1109/CVPR.1996.517097 (reprojection onto planes)
Bouguet, J.-Y. (2001). Pyramidal implementation of the affine Lucas Kanade
feature tracker. Intel Corporation.
Kalal, Z., Mikolajczyk, K. and Matas, J. (2010). Forward-backward error:
automatic detection of tracking failures. ICPR 2010, 2756-2759.
doi:10.1109/ICPR.2010.675
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from allsky_core.errors import DegenerateGeometryError, InputError, NoDetectionError, NoOverlapError
from allsky_core.geometry._common import (
    DEFAULT_SEGMENTATION,
    baseline_enu,
    check_views,
    label_clouds,
    labels_at,
    mask_or_segment,
    representative_pixel,
    robust_location,
    as_position,
    soft_cloud_mask,
    to_gray_u8,
)
from allsky_core.geometry.features import lk_track_points, refine_matches_lk, sift_matches, track_lk_both_ways
from allsky_core.geometry.planesweep import plane_maps, plane_maps_many
from allsky_core.geometry.results import CloudBaseResult, aggregate
from allsky_core.geometry.triangulate import triangulate_rays

__all__ = [
    "epipolar_residual_rad",
    "ransac_epipolar",
    "triangulate_matches",
    "PlaneGrid",
    "cloud_plane_grid",
    "plane_grid_rays",
    "coarse_plane_height",
    "far_outline_band",
    "cloud_shape",
    "plane_check",
    "rectified_matches",
    "RectifiedMatches",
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
    cam_dirs = np.asarray(directions_enu, float) @ camera.mount.rotation
    theta = np.arccos(np.clip(cam_dirs[..., 2], -1, 1))
    drdt, r_over_sin = camera.lens.local_scales(theta)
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


# -- matching on a common horizontal plane ---------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PlaneGrid:
    """A north-up grid of ground slopes q = (east, north) / up around one cloud, seen from station A.

    Map pixel (x, y) = (column, row) is the slope ``(east0 + step x, north0 - step y)``;
    on the plane ``up = h`` it is the point ``h (q_e, q_n, 1)`` in A's ENU frame.

    Attributes
    ----------
    qe, qn : ndarray of shape (M, N)
        East and north slope of each map pixel [-].
    east0, north0 : float
        Slope of map pixel (0, 0) [-].
    step : float
        Slope per map pixel [-].
    """

    qe: np.ndarray
    qn: np.ndarray
    east0: float
    north0: float
    step: float

    @property
    def shape(self):
        return self.qe.shape

    def slopes(self, pixels):
        """Slopes (q_e, q_n) of map pixels (x, y) [-], linear in x and y (the grid is uniform)."""
        p = np.asarray(pixels, float)
        return np.stack([self.east0 + self.step * p[..., 0], self.north0 - self.step * p[..., 1]], axis=-1)


def cloud_plane_grid(camera_a, region, *, oversample: float = 1.5, margin_px: int = 12, max_px: int = 256):
    """A :class:`PlaneGrid` covering an image region of camera A, plus a margin.

    The step is the median, over the region, of the slope change across one
    image pixel (the finer of the two image directions), divided by
    ``oversample``; a larger step keeps the map within ``max_px``.

    Parameters
    ----------
    camera_a : Camera
        Camera of station A (the ENU origin).
    region : ndarray of bool, shape (H, W)
        Pixels of the cloud in A's image.
    oversample : float
        Map pixels per image pixel at the cloud [-].
    margin_px : int
        Map pixels added around the region's extent [px].
    max_px : int
        Largest map side [px].

    Returns
    -------
    PlaneGrid or None
        None when fewer than 3 region pixels look more than 3 deg above the horizon.
    """
    vv, uu = np.nonzero(region)
    # directions of the region's pixels and of their right and lower neighbours: whole pixels, so
    # read from the camera's per-pixel directions (cached, Camera.unproject) where they exist
    grid_d, grid_ok = camera_a.unproject(camera_a.lens.pixel_grid())
    h_px, w_px = grid_ok.shape

    def directions(du, dv):
        u, v = uu + du, vv + dv
        inside = (u < w_px) & (v < h_px)
        if inside.all():
            return grid_d[v, u], grid_ok[v, u]
        d = np.empty((u.size, 3))
        ok = np.empty(u.size, bool)
        d[inside], ok[inside] = grid_d[v[inside], u[inside]], grid_ok[v[inside], u[inside]]
        d[~inside], ok[~inside] = camera_a.unproject(np.stack([u[~inside], v[~inside]], -1).astype(float))
        return d, ok

    (d0, ok0), (d1, ok1), (d2, ok2) = directions(0, 0), directions(1, 0), directions(0, 1)
    up = 0.05  # about 3 deg above the horizon
    ok = ok0 & ok1 & ok2 & (d0[:, 2] > up) & (d1[:, 2] > up) & (d2[:, 2] > up)
    if ok.sum() < 3:
        return None
    q0, q1, q2 = (d[ok, :2] / d[ok, 2:] for d in (d0, d1, d2))
    dq = np.minimum(np.linalg.norm(q1 - q0, axis=1), np.linalg.norm(q2 - q0, axis=1))
    lo, hi = q0.min(axis=0), q0.max(axis=0)
    step = max(float(np.median(dq)) / oversample, float((hi - lo).max()) / max(max_px - 2 * margin_px, 1))
    ne = int(math.ceil((hi[0] - lo[0]) / step)) + 2 * margin_px + 1
    nn = int(math.ceil((hi[1] - lo[1]) / step)) + 2 * margin_px + 1
    e0, n0 = lo[0] - margin_px * step, hi[1] + margin_px * step
    qe, qn = np.meshgrid(e0 + step * np.arange(ne), n0 - step * np.arange(nn))
    return PlaneGrid(qe, qn, float(e0), float(n0), float(step))


def plane_grid_rays(grid: PlaneGrid, pixels_map, height_m: float, station_enu_m):
    """Unit ENU rays from a station through map pixels of a plane grid: the inverse of :func:`plane_maps`.

    Map pixel (x, y) is the plane point ``height_m (q_e, q_n, 1)`` (A's ENU
    frame); the ray is the direction from ``station_enu_m`` to it, the ray that
    :func:`~allsky_core.geometry.planesweep.plane_maps` sampled for that map pixel.

    Parameters
    ----------
    grid : PlaneGrid
    pixels_map : array_like of shape (N, 2)
        (x, y) on the map [map px].
    height_m : float
        Height of the plane above station A [m].
    station_enu_m : array_like of shape (3,)
        Station position in A's ENU frame [m].

    Returns
    -------
    ndarray of shape (N, 3)
        Unit directions [-].
    """
    q = grid.slopes(pixels_map)
    p = np.concatenate([height_m * q, np.full(q.shape[:-1] + (1,), float(height_m))], axis=-1)
    r = p - np.asarray(station_enu_m, float)
    return r / np.linalg.norm(r, axis=-1, keepdims=True)


def coarse_plane_height(region_map, valid_a, mask_b, camera_b, station_b_enu_m, grid: PlaneGrid, heights_m):
    """The candidate plane height at which B's cloud mask best overlaps A's cloud region (intersection over union).

    Only a starting plane for the matching: the heights come from the
    triangulated rays, not from this plane.

    Parameters
    ----------
    region_map : ndarray of float, shape (M, N)
        A's cloud region on the grid (0 or 1) [-].
    valid_a : ndarray of bool, shape (M, N)
        Map pixels inside A's view.
    mask_b : ndarray of bool, shape (H, W)
        B's cloud mask in B's image.
    camera_b : Camera
    station_b_enu_m : array_like of shape (3,)
        B in A's ENU frame [m].
    grid : PlaneGrid
    heights_m : array_like
        Candidate heights above A [m].

    Returns
    -------
    height_m : float
        Best candidate [m]; NaN if no candidate overlaps.
    iou : ndarray
        Intersection over union for each candidate [-].
    """
    fb = np.asarray(mask_b, np.float32)
    hs = np.asarray(heights_m, float)
    iou = np.zeros(hs.size)
    mus, mvs, vals = plane_maps_many(camera_b, station_b_enu_m, hs, grid.qe, grid.qn)
    for j, (mu, mv, val) in enumerate(zip(mus, mvs, vals)):
        mb = cv2.remap(fb, mu, mv, cv2.INTER_LINEAR, borderValue=0.0)
        w = val & valid_a
        union = float(np.sum(np.maximum(region_map, mb)[w]))
        iou[j] = float(np.sum(np.minimum(region_map, mb)[w])) / union if union > 0 else 0.0
    if not np.any(iou > 0):
        return math.nan, iou
    return float(hs[int(np.argmax(iou))]), iou


def far_outline_band(region_map, grid: PlaneGrid, height_m: float, stations_enu_m, *, far_cos: float = 0.5,
                     sigma_px: float = 1.5, dilate_px: int = 2, min_gradient: float = 0.02):
    """Map pixels on the far outline of a cloud region: outward normal facing away from every station.

    The far outline of a cloud with a flat base is the base's edge in every
    view (:mod:`~allsky_core.geometry.planesweep` module notes); the near
    outline is formed by the sides and top, which each station sees from its
    own side.

    Parameters
    ----------
    region_map : ndarray, shape (M, N)
        The cloud region on the grid (0/1 or grey) [-].
    grid : PlaneGrid
    height_m : float
        Plane height above A used for the directions from the stations [m].
    stations_enu_m : sequence of array_like (3,)
        Station positions in A's ENU frame [m].
    far_cos : float
        The cosine between the outward normal and the horizontal direction
        from each station must exceed this [-].
    sigma_px : float
        Smoothing of the region before its gradient [map px].
    dilate_px : int
        The band reaches this far outside the region [map px].
    min_gradient : float
        Smallest gradient magnitude of the smoothed region [1/map px].

    Returns
    -------
    ndarray of bool, shape (M, N)
    """
    outline, facing = _outline_facing(region_map, grid, height_m, stations_enu_m, sigma_px=sigma_px,
                                      dilate_px=dilate_px, min_gradient=min_gradient)
    return outline & (facing > far_cos)


def _outline_facing(region_map, grid, height_m, stations_enu_m, *, sigma_px=1.5, dilate_px=2, min_gradient=0.02):
    """The outline band of a map region and, on it, how far its outward normal faces away from the stations.

    Returns the band (gradient above ``min_gradient``, within ``dilate_px`` of
    the region) and the smallest, over the stations, cosine between the
    outward normal and the horizontal direction from the station [-]
    (:func:`far_outline_band` keeps the band where it exceeds ``far_cos``).
    """
    f = cv2.GaussianBlur(np.asarray(region_map, np.float32), (0, 0), sigma_px)
    gy, gx = np.gradient(f)
    ne, nn = -gx, gy  # outward normal (east, north): the map is north-up
    gm = np.hypot(ne, nn) + 1e-12
    e, n = height_m * grid.qe, height_m * grid.qn
    facing = np.full(gm.shape, np.inf)
    for st in stations_enu_m:
        de, dn = e - st[0], n - st[1]
        facing = np.minimum(facing, (ne * de + nn * dn) / (gm * (np.hypot(de, dn) + 1e-9)))
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
    near_region = cv2.dilate((np.asarray(region_map) > 0.5).astype(np.uint8), k).astype(bool)
    return (gm > min_gradient) & near_region, facing


def _outline_bands(region, grid, h0, stations, far_cos, valid):
    """(whole outline, far outline, near outline) bands of a map region, inside ``valid``."""
    band, facing = _outline_facing(region, grid, h0, stations)
    outline = band & valid
    far = outline & (facing > far_cos)
    near = outline & ~(facing > 0.0)
    return outline, far, near


def _plane_image(src, map_u, map_v):
    """A float32 image [DN] resampled onto a plane grid (:func:`plane_maps` maps) as uint8, zero outside the view."""
    return np.clip(cv2.remap(src, map_u, map_v, cv2.INTER_LINEAR, borderValue=0.0), 0, 255).astype(np.uint8)


def plane_check(matches, grid: PlaneGrid, height_m: float, baseline_m, map_a, image_b, camera_b, *,
                shift_px: float = 3.0, tolerance_px: float = 1.0, window_px: int = 11, levels: int = 2,
                smooth_px: float = 1.0) -> np.ndarray:
    """Which tracks on the plane maps do not depend on the plane: track again on a second plane.

    A tracker that does not lock onto the structure (a corner on a straight
    outline parallel to the baseline, a flat patch) returns a flow near zero,
    and zero flow on the plane maps is a pair of rays that meet on that plane:
    the epipolar constraint holds and the height is the plane's. So every
    track is repeated on B's map for a second plane, where each ray of B
    lies ``shift_px`` map pixels further along the baseline: a corner seeded
    in A is tracked from A's map (which does not depend on the plane) into
    that map, a corner seeded in B from its predicted position there into
    A's map, both without an initial flow; the track is kept when it lands
    within ``tolerance_px`` of where the first track's rays predict.

    Parameters
    ----------
    matches : Matches
        Tracks on A's map and on B's map at ``height_m`` (``seeded_in`` set) [map px].
    grid : PlaneGrid
    height_m : float
        Plane of the first tracking, above A [m].
    baseline_m : array_like (3,)
        B in A's ENU frame [m].
    map_a : ndarray of uint8
        A's map (as tracked).
    image_b : ndarray (H, W)
        The image of B that was resampled into B's map [DN].
    camera_b : Camera
    shift_px, tolerance_px : float
        Shift between the two planes and largest disagreement [map px].
    window_px, levels, smooth_px
        Lucas-Kanade settings, as for the first tracking.

    Returns
    -------
    ndarray of bool, shape (M,)
        All True when the baseline is vertical (no shift along it).
    """
    b = np.asarray(baseline_m, float)
    n = len(matches)
    bh = float(np.hypot(b[0], b[1]))
    if n == 0 or bh < 1e-6 or shift_px <= 0:
        return np.ones(n, bool)
    h1 = 1.0 / (1.0 / height_m + shift_px * grid.step / bh)
    mu, mv, _ = plane_maps(camera_b, b, h1, grid.qe, grid.qn)
    map_b1 = _plane_image(np.asarray(image_b, np.float32), mu, mv)
    rb = plane_grid_rays(grid, matches.pixels_b, height_m, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (h1 - b[2]) / rb[:, 2]
    p = b + t[:, None] * rb
    pred = np.stack([(p[:, 0] / h1 - grid.east0) / grid.step, (grid.north0 - p[:, 1] / h1) / grid.step], axis=-1)
    src = np.zeros(n, int) if matches.seeded_in is None else np.asarray(matches.seeded_in)
    keep = np.zeros(n, bool)
    lk = dict(window_px=window_px, levels=levels, smooth_px=smooth_px, max_fb_error_px=tolerance_px)
    fa, fb = src == 0, src == 1
    if fa.any():
        q, ok = lk_track_points(map_a, map_b1, matches.pixels_a[fa], **lk)
        keep[fa] = ok & (np.linalg.norm(q - pred[fa], axis=1) < tolerance_px)
    if fb.any():
        good = np.all(np.isfinite(pred[fb]), axis=1)
        q, ok = lk_track_points(map_b1, map_a, np.where(good[:, None], pred[fb], 0.0), **lk)
        keep[fb] = good & ok & (np.linalg.norm(q - matches.pixels_a[fb], axis=1) < tolerance_px)
    return keep


@dataclasses.dataclass(frozen=True)
class RectifiedMatches:
    """Correspondences found on a common horizontal plane, as rays of the two stations.

    Attributes
    ----------
    rays_a, rays_b : ndarray of shape (M, 3)
        Unit ENU directions from A and from B [-].
    pixels_a, pixels_b : ndarray of shape (M, 2)
        The same points in A's and B's images (u, v) [px].
    cloud : ndarray of int, shape (M,)
        Cloud region (label in A's image) whose map each match was found on [-].
    plane_height_m : dict
        Plane height (above A) each cloud was reprojected onto [m].
    n_tracks : dict
        Matches per cloud [-].
    n_keypoints : tuple of int
        Corners seeded in A's and in B's maps, all clouds [-].
    n_plane_check : tuple of int
        Tracks before and after the plane check (:func:`plane_check`) [-].
    side : ndarray of int, shape (M,)
        Where the match was seeded on its cloud's outline: 1 far outline
        (facing away from both stations), 0 near outline (facing a station),
        -1 neither or not on the outline.
    skipped : tuple of int
        Clouds left out because the coarse plane search found no overlap or
        its best plane at a limit of the search (haze, glare, a cloud only
        one station sees) [-].
    """

    rays_a: np.ndarray
    rays_b: np.ndarray
    pixels_a: np.ndarray
    pixels_b: np.ndarray
    cloud: np.ndarray
    plane_height_m: dict
    n_tracks: dict
    n_keypoints: tuple
    n_plane_check: tuple = (0, 0)
    side: np.ndarray | None = None
    skipped: tuple = ()

    def __len__(self) -> int:
        return int(self.rays_a.shape[0])


#: Coarse candidate planes for the reprojection: log-spaced heights above station A [m].
SEARCH_HEIGHTS_M = np.geomspace(150.0, 8000.0, 40)


def rectified_matches(image_a, image_b, camera_a, camera_b, baseline_m, labels, mask_b, *,
                      plane_height_m=None, search_heights_m=None, matcher: str = "lk", seeds: str = "outline",
                      track_image: str | None = None, bidirectional: bool = True, ratio: float = 0.8,
                      window_px: int = 11, levels: int = 2, max_fb_error_px: float = 1.0, smooth_px: float = 1.0,
                      far_cos: float = 0.5, oversample: float = 1.5, max_map_px: int = 256,
                      plane_check_px: float = 3.0) -> RectifiedMatches:
    """Match each cloud of A in images of both stations reprojected onto one horizontal plane.

    For each cloud region k of A: a :class:`PlaneGrid` around it
    (:func:`cloud_plane_grid`); a plane height h_k above A (given, or the
    coarse mask overlap maximum :func:`coarse_plane_height`); both images
    resampled onto that plane (:func:`~allsky_core.geometry.planesweep.plane_maps`,
    ``cv2.remap``). On this plane a horizontal surface at any height H looks
    the same from A and from B up to a shift ``b (1/h - 1/H)`` along the
    baseline: fisheye distortion and the different view directions are gone
    and the disparity is small. Correspondences there (corners tracked by
    pyramidal Lucas-Kanade with a forward-backward check, or SIFT with
    Lowe's ratio test) are mapped back to each station's rays through the
    plane (:func:`plane_grid_rays`); the plane only guides the search, the
    height comes from triangulating these rays.

    Parameters
    ----------
    image_a, image_b : ndarray, shape (H, W, 3)
        sRGB images of A and B [DN].
    camera_a, camera_b : Camera
    baseline_m : array_like of shape (3,)
        B in A's ENU frame [m].
    labels : ndarray of int, shape (H, W)
        Cloud regions of A (1..n), :func:`~allsky_core.geometry._common.label_clouds`.
    mask_b : ndarray of bool, shape (H, W)
        Cloud pixels of B.
    plane_height_m : float or mapping, optional
        Plane height above A for every cloud, or per cloud label (missing
        labels are searched) [m]; by default :func:`coarse_plane_height` over
        ``search_heights_m``; a cloud whose best candidate is the lowest or
        highest one is left out (:attr:`RectifiedMatches.skipped`).
    search_heights_m : array_like, optional
        Candidates of the coarse search [m]; :data:`SEARCH_HEIGHTS_M` by default.
    matcher : str
        ``"lk"``: corners tracked both ways by pyramidal Lucas-Kanade
        (:func:`~allsky_core.geometry.features.track_lk_both_ways`);
        ``"sift"``: SIFT on the reprojected images with Lowe's ratio test and
        mutual best matches (:func:`~allsky_core.geometry.features.sift_matches`).
    seeds : str
        ``"outline"``: corners on the whole outline, each match labelled far
        or near (:attr:`RectifiedMatches.side`, :func:`far_outline_band`);
        ``"far"``: on the far outline only (the base's edge of an isolated
        cloud); ``"all"``: anywhere on the cloud (a textured layer).
        ``matcher="lk"`` only.
    track_image : str, optional
        ``"mask"`` (default for ``"lk"``): match the grey-level cloud masks
        (:func:`~allsky_core.geometry._common.soft_cloud_mask`: outline
        shape, insensitive to the shading of the base); ``"grey"`` (default
        for ``"sift"``): the luma; ``"both"``: their mean.
    bidirectional : bool
        Also seed corners in B's map and track them into A's (``"lk"``).
    ratio : float
        Lowe's ratio for ``"sift"`` [-].
    window_px, levels, max_fb_error_px, smooth_px
        Lucas-Kanade window [map px], pyramid levels [-], forward-backward
        limit [map px], smoothing before tracking [map px].
    far_cos : float
        See :func:`far_outline_band` [-].
    oversample, max_map_px
        See :func:`cloud_plane_grid` [-], [px].

    Returns
    -------
    RectifiedMatches

    Raises
    ------
    InputError
        Unknown ``matcher``, ``seeds`` or ``track_image``, or a plane height that is not positive.
    NoDetectionError
        No match on any cloud.
    """
    if matcher not in ("lk", "sift"):
        raise InputError(f"matcher: expected 'lk' or 'sift', got {matcher!r}")
    if seeds not in ("outline", "far", "all"):
        raise InputError(f"seeds: expected 'outline', 'far' or 'all', got {seeds!r}")
    if track_image is None:
        track_image = "mask" if matcher == "lk" else "grey"
    if track_image not in ("mask", "grey", "both"):
        raise InputError(f"track_image: expected 'mask', 'grey' or 'both', got {track_image!r}")
    b = np.asarray(baseline_m, float)
    zero = np.zeros(3)
    hs = SEARCH_HEIGHTS_M if search_heights_m is None else np.asarray(search_heights_m, float)
    mask_a = labels > 0
    mask_b = np.asarray(mask_b, bool)
    src_a, src_b = to_gray_u8(image_a).astype(np.float32), to_gray_u8(image_b).astype(np.float32)
    if track_image in ("mask", "both"):
        soft_a = np.clip(soft_cloud_mask(image_a, mask_a) * 255.0, 0, 255).astype(np.float32)
        soft_b = np.clip(soft_cloud_mask(image_b, mask_b) * 255.0, 0, 255).astype(np.float32)
        if track_image == "both":
            soft_a, soft_b = 0.5 * (soft_a + src_a), 0.5 * (soft_b + src_b)
        src_a, src_b = soft_a, soft_b
    lab_f = labels.astype(np.float32)
    fb = mask_b.astype(np.float32)
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))

    def grown(mask, valid):  # a cloud region and a 2 px band around it, inside a map's view
        return cv2.dilate(mask.astype(np.uint8), ker).astype(bool) & valid

    grow = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (17, 17))
    out = {key: [] for key in ("ra", "rb", "k", "side")}
    heights, n_tracks, n_kp, n_checked, skipped = {}, {}, [0, 0], [0, 0], []
    for k in range(1, int(labels.max()) + 1):
        grid = cloud_plane_grid(camera_a, labels == k, oversample=oversample, max_px=max_map_px)
        if grid is None:
            continue
        mua, mva, vala = plane_maps(camera_a, zero, 1.0, grid.qe, grid.qn)
        region = (cv2.remap(lab_f, mua, mva, cv2.INTER_NEAREST, borderValue=0.0) == k).astype(np.float32)
        region[~vala] = 0.0
        if not region.any():
            continue
        if isinstance(plane_height_m, dict) and k in plane_height_m:
            h0 = float(plane_height_m[k])
        elif plane_height_m is not None and not isinstance(plane_height_m, dict):
            h0 = float(plane_height_m)
        else:
            h0, _ = coarse_plane_height(region, vala, fb, camera_b, b, grid, hs)  # fb: mask_b as float32, once
            if not np.isfinite(h0) or h0 in (hs.min(), hs.max()):
                # no overlap, or best at a limit of the search: not a cloud both stations see
                # (haze, glare, or a cloud only one of them sees)
                skipped.append(k)
                continue
        if not (np.isfinite(h0) and h0 > 0):
            raise InputError(f"plane_height_m: expected a positive height above station A [m], got {h0!r} for cloud {k}")
        mub, mvb, valb = plane_maps(camera_b, b, h0, grid.qe, grid.qn)
        map_a, map_b = _plane_image(src_a, mua, mva), _plane_image(src_b, mub, mvb)
        mb_map = cv2.remap(fb, mub, mvb, cv2.INTER_LINEAR, borderValue=0.0) > 0.5
        try:
            if matcher == "lk":
                lk = dict(window_px=window_px, levels=levels, max_fb_error_px=max_fb_error_px, smooth_px=smooth_px,
                          quality=0.01, min_distance_px=3.0)
                region_b = (mb_map & cv2.dilate(region.astype(np.uint8), grow).astype(bool)).astype(np.float32)
                bands = [_outline_bands(reg, grid, h0, (zero, b), far_cos, val)
                         for reg, val in ((region, vala), (region_b, valb))]
                if seeds == "far":
                    seed_a, seed_b = bands[0][1], bands[1][1]
                elif seeds == "outline":
                    seed_a, seed_b = bands[0][0], bands[1][0]
                else:
                    seed_a, seed_b = grown(region, vala), grown(region_b, valb)
                m = track_lk_both_ways(map_a, map_b, seed_a, seed_b if bidirectional else None, **lk)
            else:
                seed_a, seed_b = grown(region, vala), grown(mb_map, valb)
                m = sift_matches(map_a, map_b, seed_a, seed_b, ratio=ratio)
        except NoDetectionError:
            continue
        # keep matches inside both maps' views
        ok = np.ones(len(m), bool)
        for pix, val in ((m.pixels_a, vala), (m.pixels_b, valb)):
            xi = np.round(pix[:, 0]).astype(int)
            yi = np.round(pix[:, 1]).astype(int)
            inside = (xi >= 0) & (yi >= 0) & (xi < val.shape[1]) & (yi < val.shape[0])
            ok &= inside
            ok[inside] &= val[yi[inside], xi[inside]]
        m = m.subset(ok)
        side = np.full(len(m), -1)
        if matcher == "lk" and len(m):
            for i, (_, far_i, near_i) in enumerate(bands):
                sel = m.seeded_in == i
                pix = (m.pixels_a if i == 0 else m.pixels_b)[sel]
                xi = np.clip(np.round(pix[:, 0]).astype(int), 0, far_i.shape[1] - 1)
                yi = np.clip(np.round(pix[:, 1]).astype(int), 0, far_i.shape[0] - 1)
                side[sel] = np.where(far_i[yi, xi], 1, np.where(near_i[yi, xi], 0, -1))
        if matcher == "lk" and plane_check_px > 0 and len(m):
            keep = plane_check(m, grid, h0, b, map_a, src_b, camera_b, shift_px=plane_check_px,
                               tolerance_px=max_fb_error_px, window_px=window_px, levels=levels, smooth_px=smooth_px)
            n_checked[0] += len(m)
            m, side = m.subset(keep), side[keep]
            n_checked[1] += len(m)
        n_kp[0] += m.n_keypoints[0]
        n_kp[1] += m.n_keypoints[1] if len(m.n_keypoints) > 1 else 0
        heights[k] = h0
        n_tracks[k] = len(m)
        if not len(m):
            continue
        out["ra"].append(plane_grid_rays(grid, m.pixels_a, h0, zero))
        out["rb"].append(plane_grid_rays(grid, m.pixels_b, h0, b))
        out["k"].append(np.full(len(m), k))
        out["side"].append(side)
    if not out["ra"]:
        raise NoDetectionError(
            f"image_a/image_b: no correspondence on the reprojected cloud maps of {int(labels.max())} cloud(s) "
            f"(matcher {matcher!r}, seeds {seeds!r})"
        )
    ra, rb = np.concatenate(out["ra"]), np.concatenate(out["rb"])
    pa, _ = camera_a.project(ra)
    pb, _ = camera_b.project(rb)
    return RectifiedMatches(ra, rb, pa, pb, np.concatenate(out["k"]), heights, n_tracks, tuple(n_kp), tuple(n_checked),
                            np.concatenate(out["side"]), tuple(skipped))


def cloud_shape(heights_m, cloud, side, n_clouds: int, *, min_points: int = 3, flat_tolerance: float = 0.04):
    """Whether the clouds are 3-D (near outline above the far outline) or flat (one height all round).

    The far outline of a 3-D cloud is its base's edge in every view; its near
    outline is formed by the sides and top, which each station sees from its
    own side, so matches there triangulate higher (on the benchmark's
    cumulus 4-28 % of the base height, median 9 %). A flat cloud (a layer
    patch, a thin plate) has its outline at one height all round. Per cloud
    with at least ``min_points`` near and far matches, the relative
    difference of the median heights, (near - far) / far, is taken; the
    clouds are ``"3d"`` when the median of these exceeds ``flat_tolerance``,
    ``"flat"`` otherwise, and ``"3d"`` (isolated clouds) when no cloud has both.

    Parameters
    ----------
    heights_m : ndarray of shape (M,)
        Triangulated heights above A [m].
    cloud : ndarray of int, shape (M,)
        Cloud label of each point [-].
    side : ndarray of int, shape (M,) or None
        Outline side of each point (:class:`RectifiedMatches`); None: not known.
    n_clouds : int
        Number of cloud labels [-].
    min_points : int
        Fewest near and far points for a cloud to count [-].
    flat_tolerance : float
        Largest relative near-far difference of a flat cloud [-].

    Returns
    -------
    shape : str
        ``"3d"``, ``"flat"`` or ``"unknown"`` (``side`` is None).
    difference : float
        The median relative difference (NaN when no cloud counts) [-].
    per_cloud : dict
        Relative difference per cloud label [-].
    """
    if side is None:
        return "unknown", math.nan, {}
    h = np.asarray(heights_m, float)
    diffs = {}
    for k in range(1, n_clouds + 1):
        far = (cloud == k) & (side == 1)
        near = (cloud == k) & (side == 0)
        if far.sum() >= min_points and near.sum() >= min_points:
            mf = float(np.median(h[far]))
            diffs[k] = (float(np.median(h[near])) - mf) / mf
    if not diffs:
        return "3d", math.nan, diffs
    d = float(np.median(list(diffs.values())))
    return ("3d" if d > flat_tolerance else "flat"), d, diffs


#: Fewest epipolar inliers of the raw SIFT matches for them to give camera B's rotation [-].
MIN_ROTATION_MATCHES = 20


def _rotation_from_descriptors(ia, ib, cam_a, cam_b, mask_a, mask_b, b, ratio, threshold_px, max_zenith_deg, seed):
    """Camera B's small rotation from SIFT matches of the fisheye images (textured skies), or zero.

    Outline tracks on the plane maps see only the part of a rotation normal
    to each outline (on a textured layer with B's heading 1 deg off they
    recover 0.8 deg); descriptor matches over the image see all of it. Used
    when at least :data:`MIN_ROTATION_MATCHES` of them are epipolar inliers.
    """
    try:
        m = refine_matches_lk(ia, ib, sift_matches(ia, ib, mask_a, mask_b, ratio=ratio))
    except NoDetectionError:
        return np.zeros(3), 0
    da, va = cam_a.unproject(m.pixels_a)
    db, vb = cam_b.unproject(m.pixels_b)
    cz = math.cos(math.radians(max_zenith_deg))
    ok = va & vb & (da[:, 2] > cz) & (db[:, 2] > cz)
    if ok.sum() < MIN_ROTATION_MATCHES:
        return np.zeros(3), 0
    thr = threshold_px * _angle_per_px(cam_a, da[ok])
    inl, omega, _ = ransac_epipolar(da[ok], db[ok], b, thr, refine_rotation=True, seed=seed)
    if inl.sum() < MIN_ROTATION_MATCHES:
        return np.zeros(3), 0
    return omega, int(inl.sum())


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
    segmentation: str = DEFAULT_SEGMENTATION,
    ratio: float = 0.8,
    epipolar_threshold_px: float = 1.5,
    refine_rotation: bool = False,
    subpixel: bool = True,
    base_statistic: str = "auto",
    base_quantile: float = 0.2,
    max_zenith_deg: float = 80.0,
    min_angle_deg: float = 2.0,
    min_pixels: int = 20,
    min_points: int = 3,
    seed: int = 0,
    utc=None,
    sun_exclusion_deg: float = 20.0,
    matcher: str = "lk",
    seeds: str = "outline",
    track_image: str | None = None,
    bidirectional: bool = True,
    plane_height_m=None,
    search_heights_m=None,
    lk_window_px: int = 11,
    max_fb_error_px: float = 1.0,
    cloud_type: str = "3d",
    flat_tolerance: float = 0.04,
) -> CloudBaseResult:
    """Cloud-base altitude by sparse stereo between two calibrated all-sky cameras.

    By default (``matcher="lk"``) each cloud of A is matched on a common
    horizontal plane (:func:`rectified_matches`): both images are reprojected
    onto a plane at a coarse height of that cloud, corners of the far outline
    (the base's edge) of either view are tracked into the other by pyramidal
    Lucas-Kanade with a forward-backward check, and mapped back to the rays
    of A and B. The rays then pass the spherical epipolar RANSAC
    (:func:`ransac_epipolar`) and are triangulated by the least-squares
    closest point (:func:`~allsky_core.geometry.triangulate.triangulate_rays`);
    the plane only guides the search. ``matcher="sift_raw"`` is the earlier
    path: SIFT on the fisheye images themselves (raw descriptors fail on
    renders: distortion and view direction differ between the stations).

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
        Lowe's ratio (``matcher="sift"`` and ``"sift_raw"``) [-].
    epipolar_threshold_px : float
        Largest epipolar residual, in pixels of image A at the feature [px].
    refine_rotation : bool
        Estimate a small rotation of camera B in the RANSAC (calibration
        errors). With the plane matchers it comes from SIFT matches of the
        fisheye images when at least :data:`MIN_ROTATION_MATCHES` are epipolar
        inliers (textured skies), otherwise from the tracks
        (``diagnostics["rotation_from"]``).
    subpixel : bool
        ``matcher="sift_raw"``: refine B's match positions by Lucas-Kanade
        (the other matchers are sub-pixel already).
    base_statistic : str
        ``"auto"`` (default): for 3-D clouds (``cloud_type``) the
        ``base_quantile`` of the far-outline heights, for flat clouds (a
        layer) the median of all outline heights, and for ``"sift"`` /
        ``"sift_raw"`` (no outline sides) the lower mode. Otherwise
        ``"quantile"``, ``"lower_mode"`` (the lowest prominent mode,
        :func:`allsky_core.geometry.results.lower_mode`) or ``"median"``, on
        the same points. The visible far outline of a rendered cumulus lies on
        the rounding of its base edge, a few per cent above the flat base (as
        in the plane sweep's far-outline heights); the quantile 0.2 was chosen
        on the benchmark's bench clouds (module notes).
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
    matcher : str
        ``"lk"`` (default), ``"sift"`` (SIFT with the ratio test on the
        reprojected images) or ``"sift_raw"`` (SIFT on the fisheye images).
    seeds, track_image, bidirectional
        Where corners are seeded (the whole ``"outline"``, labelled far or
        near, the ``"far"`` outline only, or ``"all"`` of a cloud),
        what is matched (``"mask"``: grey-level cloud masks, ``"grey"``, ``"both"``;
        by default the masks for ``"lk"``, the luma for ``"sift"``),
        and whether B's corners are tracked into A as well; see
        :func:`rectified_matches`.
    plane_height_m : float or mapping, optional
        Height of the reprojection plane above A, for all clouds or per cloud
        label of A; by default a coarse search per cloud (:func:`coarse_plane_height`;
        clouds whose best plane is at a limit of the search are left out,
        ``diagnostics["skipped_clouds"]``) [m].
    search_heights_m : array_like, optional
        Candidate heights of that search [m].
    lk_window_px, max_fb_error_px : int, float
        Lucas-Kanade window and forward-backward limit on the plane maps [map px].
    cloud_type : str
        ``"3d"`` (default: isolated clouds; the base from the far outline),
        ``"flat"`` (a layer: the whole outline) or ``"auto"``
        (:func:`cloud_shape` decides from the near-minus-far outline heights;
        it is not reliable enough to be the default: the scenes' values were
        0.065-0.12 on the benchmark's cumulus but 0.025 on one reference pair
        of cumulus, and 0.00-0.03 on analytic layers). ``matcher="lk"`` only.
    flat_tolerance : float
        ``cloud_type="auto"``: largest relative near-minus-far outline height
        of flat clouds [-].

    Returns
    -------
    CloudBaseResult
        ``method="stereo_sparse"``; ``residuals`` are the miss distances [m];
        ``n_matches`` the correspondences before the epipolar check and
        ``n_inliers`` those triangulated; per cloud diagnostics include the
        median of the heights, the median miss distance, the median epipolar
        residual and (rectified matchers) the plane height and the number of
        tracks.

    Raises
    ------
    InputError
        Unknown ``matcher``, ``seeds``, ``track_image`` or ``base_statistic``,
        a quantile outside (0, 1), or a plane height that is not positive.
    DegenerateGeometryError
        Zero baseline.
    ImageShapeError
        An image does not match its calibration.
    NoDetectionError
        No cloud, no features, or too few geometrically consistent matches.
    NoOverlapError
        Matches exist but none triangulates in front of both cameras.
    """
    if matcher not in ("lk", "sift", "sift_raw"):
        raise InputError(f"matcher: expected 'lk', 'sift' or 'sift_raw', got {matcher!r}")
    if base_statistic not in ("auto", "quantile", "lower_mode", "median"):
        raise InputError(
            f"base_statistic: expected 'auto', 'quantile', 'lower_mode' or 'median', got {base_statistic!r}")
    if cloud_type not in ("3d", "flat", "auto"):
        raise InputError(f"cloud_type: expected '3d', 'flat' or 'auto', got {cloud_type!r}")
    if base_statistic == "quantile" and not 0.0 < base_quantile < 1.0:
        raise InputError(f"base_quantile: expected a quantile in (0, 1), got {base_quantile!r}")
    (cam_a, cam_b), (ia, ib) = check_views((image_a, image_b), (calibration_a, calibration_b), ("image_a", "image_b"))
    b = baseline_enu(position_a, position_b)
    alt0 = as_position(position_a)[2]
    ma = mask_or_segment(mask_a, ia, cam_a, segmentation, max_zenith_deg, utc, position_a, sun_exclusion_deg)
    mb = mask_or_segment(mask_b, ib, cam_b, segmentation, max_zenith_deg, utc, position_b, sun_exclusion_deg)
    labels, n_clouds = label_clouds(ma, min_pixels)
    if n_clouds == 0 or not mb.any():
        raise NoDetectionError(f"image_a/image_b: no cloud region of at least {min_pixels} px in one of the images")
    extra = {}
    if matcher == "sift_raw":
        m = sift_matches(ia, ib, labels > 0, mb, ratio=ratio)
        if subpixel:
            m = refine_matches_lk(ia, ib, m)
        da, va = cam_a.unproject(m.pixels_a)
        db, vb = cam_b.unproject(m.pixels_b)
        pix_a, pix_b, n_kp, n_m = m.pixels_a, m.pixels_b, m.n_keypoints, len(m)
        cloud_of = None
    else:
        rm = rectified_matches(ia, ib, cam_a, cam_b, b, labels, mb, plane_height_m=plane_height_m,
                               search_heights_m=search_heights_m, matcher=matcher, seeds=seeds,
                               track_image=track_image, bidirectional=bidirectional, ratio=ratio,
                               window_px=lk_window_px, max_fb_error_px=max_fb_error_px)
        da, db = rm.rays_a, rm.rays_b
        va = vb = np.ones(len(rm), bool)
        pix_a, pix_b, n_kp, n_m = rm.pixels_a, rm.pixels_b, rm.n_keypoints, len(rm)
        cloud_of = rm.cloud
        extra = {"plane_height_m": {str(k): v for k, v in rm.plane_height_m.items()},
                 "n_tracks": {str(k): v for k, v in rm.n_tracks.items()},
                 "n_plane_check": list(rm.n_plane_check),
                 "skipped_clouds": [f"{stations[0]}:{k}" for k in rm.skipped]}
    cz = math.cos(math.radians(max_zenith_deg))
    ok = va & vb & (da[:, 2] > cz) & (db[:, 2] > cz)
    if ok.sum() < min_points:
        raise NoDetectionError(f"image_a/image_b: {int(ok.sum())} of {n_m} matches inside {max_zenith_deg:g} deg zenith")
    idx = np.flatnonzero(ok)
    thr = epipolar_threshold_px * _angle_per_px(cam_a, da[idx])
    omega0, rotation_from = np.zeros(3), "none"
    if refine_rotation and matcher != "sift_raw":
        omega0, n_rot = _rotation_from_descriptors(ia, ib, cam_a, cam_b, labels > 0, mb, b, ratio,
                                                   epipolar_threshold_px, max_zenith_deg, seed)
        rotation_from = f"sift_raw ({n_rot} inliers)" if n_rot else "tracks"
    if np.any(omega0):
        inl, omega, epi = ransac_epipolar(da[idx], db[idx] @ _rodrigues(omega0).T, b, thr, seed=seed)
        omega = omega0
    else:
        inl, omega, epi = ransac_epipolar(da[idx], db[idx], b, thr, refine_rotation=refine_rotation, seed=seed)
        if refine_rotation:
            rotation_from = "tracks" if matcher != "sift_raw" else "sift_raw"
    extra["rotation_from"] = rotation_from
    rb = db[idx] @ _rodrigues(omega).T
    pts, miss = np.full((idx.size, 3), np.nan), np.full(idx.size, np.nan)
    ang = np.arccos(np.clip(np.sum(da[idx] * rb, axis=-1), -1, 1))
    use = inl & (ang > math.radians(min_angle_deg))
    if use.sum() < min_points:
        raise NoDetectionError(
            f"image_a/image_b: {int(use.sum())} of {n_m} matches satisfy the epipolar constraint "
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
    if cloud_of is None:
        lab_of = labels_at(labels, pix_a[idx][front], cam_a)
    else:
        lab_of = cloud_of[idx][front]
    label = f"{stations[0]}+{stations[1]}"
    side = None if cloud_of is None or matcher != "lk" else rm.side[idx][front]  # SIFT: no outline sides
    shape, near_minus_far, diffs = cloud_shape(h, lab_of, side, n_clouds, min_points=min_points,
                                               flat_tolerance=flat_tolerance)
    verdict = shape
    if shape != "unknown" and cloud_type != "auto":
        shape = cloud_type
    base_pts = side == 1 if shape == "3d" and side is not None else np.ones(h.size, bool)
    statistic = base_statistic
    if statistic == "auto":
        statistic = {"3d": "quantile", "flat": "median"}.get(shape, "lower_mode")
    clouds = []
    kw = dict(statistic=statistic, quantile=base_quantile, station_altitude_m=alt0)
    for k in range(1, n_clouds + 1):
        sel = (lab_of == k) & base_pts
        if sel.sum() < min_points:
            continue
        med, _ = robust_location(h[sel])
        diag = {"median_height_m": med, "median_miss_m": float(np.median(miss[front][sel])),
                "median_epipolar_rad": float(np.median(epi[front][sel])), "n_matched": int(np.sum(lab_of == k))}
        if cloud_of is not None:
            diag.update(plane_height_m=rm.plane_height_m.get(k, math.nan), n_tracks=rm.n_tracks.get(k, 0),
                        near_minus_far=diffs.get(k, math.nan))
        clouds.append(aggregate(h[sel], cloud=f"{stations[0]}:{k}", pixel=representative_pixel(labels, k),
                                diagnostics=diag, **kw))
    if base_pts.sum() < min_points:
        base_pts = np.ones(h.size, bool)
    med, _ = robust_location(h[base_pts])
    scene = aggregate(h[base_pts], cloud="scene", pixel=representative_pixel(labels, 1),
                      diagnostics={"median_height_m": med, "median_miss_m": float(np.median(miss[front]))}, **kw)
    extra.update(cloud_shape=shape, cloud_type=cloud_type, cloud_shape_test=verdict, near_minus_far=near_minus_far,
                 base_points=int(base_pts.sum()))
    return CloudBaseResult(
        method="stereo_sparse",
        scene=scene,
        clouds=tuple(clouds),
        points_enu_m=pts[front],
        residuals=miss[front],
        n_matches=n_m,
        n_inliers=int(front.sum()),
        diagnostics={
            "stations": label,
            "baseline_m": b.tolist(),
            "baseline_length_m": float(np.linalg.norm(b)),
            "rotation_b_deg": np.degrees(omega).tolist(),
            "n_epipolar_inliers": int(inl.sum()),
            "n_keypoints": list(n_kp),
            "matcher": matcher,
            "base_statistic": statistic,
            "base_quantile": base_quantile,
            "median_miss_m": float(np.median(miss[front])),
            "pixels_a": pix_a[idx][front],
            "pixels_b": pix_b[idx][front],
            **extra,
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
