"""Cloud base from one camera: two frames Δt apart and the wind at cloud level (``cldbase1``).

Thesis section 2.2.1.1, eq. 2.1-2.2 and appendix B solve the triangle camera -
cloud at t1 - cloud at t2 by the law of sines, with three cases (the cloud
stays east, crosses the north-south line, stays west). Here one vector
formulation replaces the cases: a feature seen in direction (θ, φ) lies, if
it is on the horizontal plane at height h above the camera, at the ground
position

    p(h) = h q,   q = tan θ (sin φ, cos φ)       (east, north)

and the cloud moved by the wind displacement W = v Δt (sin(φ_w+π), cos(φ_w+π))
(``wind_direction_deg`` is where the wind blows from). So h solves
h (q2 - q1) = W in the least-squares sense:

    h = (q2 - q1) · W / |q2 - q1|²,

with the perpendicular mismatch |h (q2 - q1) - W| as residual. The thesis's
formula is kept as :func:`thesis_cldbase1` for comparison.

The default ``approach="edge"`` treats the two frames as a stereo pair with
the virtual baseline -W and runs the far-outline sweep of
:mod:`~allsky_core.geometry.planesweep` (shared code: the station-altitude
fix of that sweep moved this approach too; ``approach="tracking"`` never
calls it). As in the two-camera sweep, only along-baseline outline pixels
(outline normal within 37 deg of W, ``frontier_cos=0.8``; where the height
is best conditioned, not frontier points: planesweep module notes) enter a low
quantile (0.05), and their spread enters the sigma. On the geometry
benchmark (bench/bench_geometry.py, 256 px, noise, 4 projections x surface /
volume, height above the station) this took the median |relative error|
from 5.5 % to 4.2 % on the bench clouds (where it was chosen) and from 2.4 %
to 1.5 % on the validation clouds, the 95 % intervals holding the truth in
10 -> 20 of 24 and 17 -> 21 of 23 clouds. The all-pixel quantile 0.05 had a
lower bench median (3.4 %) but by opposite errors per height (+4 % at
1500 m, -10 % at 3000 m, worst 16 %: an outline across W slides along
itself) and covered 11 of 24. The along-baseline heights still lie on the
rounded base edge: +3 to +5 % at 500-1500 m on the bench clouds.
"""

from __future__ import annotations

import math

import numpy as np

from allsky_core.errors import BelowHorizonError, DegenerateGeometryError, InputError, NoDetectionError
from allsky_core.geometry._common import (
    DEFAULT_SEGMENTATION,
    as_camera,
    as_position,
    enu_to_geodetic,
    check_image,
    check_image_camera,
    cloud_mask as _cloud_mask,
    label_clouds_or_raise,
    labels_at,
    mask_or_segment,
    representative_pixel,
)
from allsky_core.geometry.features import sift_matches, track_lk
from allsky_core.geometry.results import CloudBaseResult, aggregate

__all__ = [
    "wind_displacement_m",
    "frame_station",
    "heights_from_tracks",
    "cloud_base_one_camera",
    "thesis_inclination_map",
    "thesis_cldbase1",
]


def wind_displacement_m(wind_speed_mps: float, wind_direction_deg: float, dt_s: float) -> np.ndarray:
    """Horizontal displacement (east, north) of a cloud carried by the wind [m].

    Parameters
    ----------
    wind_speed_mps : float
        Wind speed at cloud level [m/s].
    wind_direction_deg : float
        Meteorological direction, where the wind blows from [deg].
    dt_s : float
        Time between the frames [s].

    Raises
    ------
    InputError
        Δt = 0, no wind, or non-finite values.
    """
    for name, v in (("wind_speed_mps", wind_speed_mps), ("wind_direction_deg", wind_direction_deg), ("dt_s", dt_s)):
        if v is None or not np.isfinite(v):
            raise InputError(f"{name}: expected a finite number, got {v!r}")
    if dt_s == 0:
        raise InputError("dt_s: the two frames are simultaneous (Δt = 0 s); expected a time difference")
    if wind_speed_mps <= 0:
        raise InputError(f"wind_speed_mps: expected a positive wind speed at cloud level, got {wind_speed_mps!r}")
    to = math.radians(wind_direction_deg + 180.0)
    return wind_speed_mps * dt_s * np.array([math.sin(to), math.cos(to)])


def frame_station(position, wind_speed_mps: float, wind_direction_deg: float, dt_s: float):
    """GPS position from which, at the first frame, the sky looked as it looks from ``position`` ``dt_s`` later.

    A cloud carried by the wind W (:func:`wind_displacement_m`) keeps its shape and height, so a
    camera at P sees at t + dt what a camera at P - W saw at t. A later frame of a station therefore
    joins :func:`~allsky_core.geometry.planesweep.cloud_base_plane_sweep` (or a network) as one
    more station at P - W, with the later image: two cameras and two frames make four views (the
    sweep pairs the first with each of the others: three baselines), whose frontier points reach
    further down a cloud's rounded lower edge than one pair's (``bench/bench_frontier.py``). The wind must be the wind at cloud level, as for
    :func:`cloud_base_one_camera`.

    Parameters
    ----------
    position : position
        The station (latitude_deg, longitude_deg, altitude_m) [deg, deg, m].
    wind_speed_mps, wind_direction_deg, dt_s : float
        Wind at cloud level (direction it blows from) and the time from the first frame [m/s, deg, s].

    Returns
    -------
    tuple of float
        (latitude_deg, longitude_deg, altitude_m) of P - W in P's ENU frame (pymap3d) [deg, deg, m].

    Raises
    ------
    InputError
        Δt = 0, no wind, or non-finite values (:func:`wind_displacement_m`).
    """
    ref = as_position(position, "position")
    w = wind_displacement_m(wind_speed_mps, wind_direction_deg, dt_s)
    lat, lon, alt = enu_to_geodetic(np.array([-w[0], -w[1], 0.0]), ref)
    return float(lat), float(lon), float(alt)


def _ground_slopes(directions):
    """q = tan θ (sin φ, cos φ) = (d_e, d_n) / d_u for ENU directions [-]."""
    d = np.asarray(directions, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return d[..., :2] / d[..., 2:3]


def heights_from_tracks(directions_1, directions_2, displacement_m, *, max_angle_deg: float = 30.0):
    """Plane heights that explain tracked directions by a known displacement.

    Parameters
    ----------
    directions_1, directions_2 : array_like of shape (N, 3)
        ENU directions of each feature in frame 1 and frame 2 [-].
    displacement_m : array_like of shape (2,)
        Horizontal displacement (east, north) of the cloud between the frames [m].
    max_angle_deg : float
        A track whose apparent ground motion direction differs from the
        displacement by more than this is rejected (NaN) [deg].

    Returns
    -------
    heights_m : ndarray of shape (N,)
        Least-squares h of ``h (q2 - q1) = W`` (NaN where rejected or below the horizon) [m].
    residual_m : ndarray of shape (N,)
        ``|h (q2 - q1) - W|``, the displacement component the plane cannot explain [m].
    """
    w = np.asarray(displacement_m, float)
    d1, d2 = np.asarray(directions_1, float), np.asarray(directions_2, float)
    dq = _ground_slopes(d2) - _ground_slopes(d1)
    with np.errstate(invalid="ignore", divide="ignore"):
        n2 = np.sum(dq * dq, axis=-1)
        h = (dq @ w) / n2
        res = np.linalg.norm(h[:, None] * dq - w, axis=-1)
        cosang = (dq @ w) / (np.sqrt(n2) * np.linalg.norm(w))
    bad = ~(d1[:, 2] > 0) | ~(d2[:, 2] > 0) | ~(cosang >= math.cos(math.radians(max_angle_deg))) | ~(h > 0)
    h = np.where(bad, np.nan, h)
    return h, np.where(bad, np.nan, res)


def cloud_base_one_camera(
    image_1,
    image_2,
    calibration,
    dt_s: float,
    wind_speed_mps: float,
    wind_direction_deg: float,
    *,
    station_altitude_m: float = 0.0,
    station: str = "A",
    cloud_mask=None,
    segmentation: str = DEFAULT_SEGMENTATION,
    tracker: str = "lk",
    max_zenith_deg: float = 80.0,
    min_pixels: int = 20,
    split: str | None = None,
    min_tracks: int = 3,
    max_angle_deg: float = 30.0,
    base_statistic: str = "lower_mode",
    base_quantile: float = 0.25,
    utc=None,
    position=None,
    sun_exclusion_deg: float = 20.0,
    approach: str = "edge",
    edge_quantile: float | None = 0.05,
    frontier_cos: float | None = 0.8,
    subpixel: bool = False,
    elevation_trend: bool = False,
) -> CloudBaseResult:
    """Cloud-base altitude from two frames of one camera and the wind (thesis eq. 2.1-2.2, vector form).

    Parameters
    ----------
    image_1, image_2 : ndarray, shape (H, W, 3)
        Frames taken ``dt_s`` apart by the same camera [DN].
    calibration : Calibration or Camera
        The camera (lens and mount).
    dt_s : float
        Time from frame 1 to frame 2 [s].
    wind_speed_mps, wind_direction_deg : float
        Wind at cloud level: speed [m/s] and meteorological direction (from) [deg].
    station_altitude_m : float
        Altitude of the camera above sea level [m].
    station : str
        Station name used in cloud labels.
    cloud_mask : ndarray of bool, optional
        Cloud pixels of frame 1; by default :func:`allsky_core.cloudiness.segment`.
    segmentation : str
        Segmentation method when ``cloud_mask`` is None.
    tracker : str
        ``"lk"`` (pyramidal Lucas-Kanade optical flow) or ``"sift"``.
    max_zenith_deg : float
        Features farther from the zenith are ignored (tan θ diverges) [deg].
    min_pixels : int
        Smallest cloud region reported on its own [px].
    split : {{'none', 'watershed'}}, optional
        Splitting of touching cloud regions (:func:`allsky_core.geometry._common.label_clouds`);
        ``None`` uses ``DEFAULT_SPLIT`` of that module [-].
    min_tracks : int
        Fewest accepted tracks for a cloud (and the scene) [-].
    max_angle_deg : float
        See :func:`heights_from_tracks` [deg].
    base_statistic : str
        ``"lower_mode"`` (default: the lowest prominent mode; features on a
        cloud's outline and sides lie above its base and give their own
        height), ``"quantile"`` (a low quantile) or ``"median"``.
    base_quantile : float
        Quantile for ``"quantile"`` [-].
    utc : str, optional
        Time of the (first) image, ISO 8601 UTC; when given, the circumsolar
        disc of ``sun_exclusion_deg`` is removed from the cloud masks (glare
        segments as cloud but has no parallax).
    sun_exclusion_deg : float
        Radius of that disc [deg].
    position : position, optional
        The station's GPS position, needed with ``utc`` [deg, deg, m].
    approach : str
        ``"edge"`` (default): far-outline sweep over height. A cloud carried
        by the wind W seen at time 2 from the camera is the cloud at time 1
        seen from a virtual camera at -W, so the two frames form a stereo
        pair with baseline -W and :func:`allsky_core.geometry.planesweep.cloud_base_plane_sweep`'s
        ``target="edge"`` applies (the far outline is the base's edge, the
        tracked features of ``"tracking"`` lie on the sides). Falls back to
        ``"tracking"`` when no cloud has a far outline. ``"tracking"``:
        feature tracks and eq. 2.1-2.2 per feature.
    edge_quantile : float or None
        Quantile of the far-outline heights for ``"edge"`` (None: lower mode);
        0.05 with ``frontier_cos=0.8``, as in the two-camera sweep, chosen on
        the geometry benchmark's bench clouds (module notes); the previous
        setting, all pixels, was 0.25 [-].
    frontier_cos : float or None
        ``"edge"``: use the far-outline pixels whose outline normal makes an
        angle with the wind displacement (the virtual baseline) whose |cos|
        exceeds this (along-baseline pixels, where a height is best
        conditioned; :func:`~allsky_core.geometry.planesweep.cloud_base_plane_sweep`),
        and add the outline-height spread to each cloud's sigma; None: every
        far-outline pixel and the bootstrap sigma alone [-].
    subpixel : bool
        ``"edge"``: compare grey-level outlines (as the two-camera sweep);
        off by default, it did not help the one-camera sweep on the benchmark.
    elevation_trend : bool
        ``"edge"``: the base at the lowest-elevation end of the outline-height
        trend (:func:`~allsky_core.geometry.planesweep._trend_quantile`); off
        by default (bench clouds 4.2 -> 3.9 %, validation 1.5 -> 1.5 %; the
        planesweep module notes).

    Returns
    -------
    CloudBaseResult
        ``method="one_camera_tracking"``; per cloud and scene median with MAD
        spread and bootstrap sigma; residuals are the wind mismatches [m].

    Raises
    ------
    InputError
        Δt = 0, no wind.
    ImageShapeError
        Frames of different sizes or not matching the calibration.
    NoDetectionError
        No cloud, no trackable feature, or fewer than ``min_tracks`` consistent tracks.
    """
    disp = wind_displacement_m(wind_speed_mps, wind_direction_deg, dt_s)
    cam = as_camera(calibration)
    im1, im2 = check_image(image_1, "image_1"), check_image(image_2, "image_2")
    if im1.shape != im2.shape:
        from allsky_core.errors import ImageShapeError

        raise ImageShapeError(f"image_2: shape {im2.shape} differs from image_1 {im1.shape}")
    check_image_camera(im1, cam, "image_1")
    mask = mask_or_segment(cloud_mask, im1, cam, segmentation, max_zenith_deg, utc, position, sun_exclusion_deg)
    labels, n_clouds = label_clouds_or_raise(mask, min_pixels, "image_1", " to track", split=split)
    if approach not in ("edge", "tracking"):
        raise InputError(f"approach: expected 'edge' or 'tracking', got {approach!r}")
    if approach == "edge":
        res = _edge_one_camera(im1, im2, cam, labels, disp, station_altitude_m, station, segmentation, utc,
                               position, sun_exclusion_deg, edge_quantile, frontier_cos=frontier_cos,
                               subpixel=subpixel, elevation_trend=elevation_trend)
        if res is not None:
            return res
    if tracker == "lk":
        m = track_lk(im1, im2, labels > 0)
    elif tracker == "sift":
        m = sift_matches(im1, im2, labels > 0, None)
    else:
        raise InputError(f"tracker: expected 'lk' or 'sift', got {tracker!r}")
    d1, v1 = cam.unproject(m.pixels_a)
    d2, v2 = cam.unproject(m.pixels_b)
    zen_lim = math.cos(math.radians(max_zenith_deg))
    ok = v1 & v2 & (d1[:, 2] > zen_lim) & (d2[:, 2] > zen_lim)
    h = np.full(len(m), np.nan)
    res = np.full(len(m), np.nan)
    if np.any(ok):
        h[ok], res[ok] = heights_from_tracks(d1[ok], d2[ok], disp, max_angle_deg=max_angle_deg)
    good = np.isfinite(h)
    if good.sum() < min_tracks:
        raise NoDetectionError(
            f"image_1/image_2: {int(good.sum())} of {len(m)} tracks move with the wind "
            f"({wind_direction_deg:g} deg, {wind_speed_mps:g} m/s); expected at least {min_tracks}"
        )
    lab_of = labels_at(labels, m.pixels_a, cam)
    clouds = []
    for k in range(1, n_clouds + 1):
        sel = good & (lab_of == k)
        if sel.sum() < min_tracks:
            continue
        clouds.append(aggregate(h[sel], station_altitude_m=station_altitude_m, cloud=f"{station}:{k}",
                                pixel=representative_pixel(labels, k), statistic=base_statistic,
                                quantile=base_quantile,
                                diagnostics={"median_residual_m": float(np.median(res[sel])),
                                             "median_height_m": float(np.median(h[sel]))}))
    scene = aggregate(h[good], station_altitude_m=station_altitude_m, cloud="scene",
                      pixel=representative_pixel(labels, 1), statistic=base_statistic, quantile=base_quantile,
                      diagnostics={"median_residual_m": float(np.median(res[good])),
                                   "median_height_m": float(np.median(h[good]))})
    pts = np.full((len(m), 3), np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        pts[:, :] = d1 * (h / d1[:, 2])[:, None]
    return CloudBaseResult(
        method="one_camera_tracking",
        scene=scene,
        clouds=tuple(clouds),
        points_enu_m=pts[good],
        residuals=res[good],
        n_matches=len(m),
        n_inliers=int(good.sum()),
        diagnostics={"tracker": tracker, "displacement_m": disp.tolist(), "n_clouds": n_clouds},
    )


def _edge_one_camera(im1, im2, cam, labels, disp, alt0, station, segmentation, utc, position, sun_exclusion_deg,
                     quantile, *, frontier_cos=None, subpixel=False, elevation_trend=False):
    """Far-outline sweep of two frames as a stereo pair with the virtual baseline -W; None if no far outline."""
    import cv2

    from allsky_core.geometry._common import soft_cloud_mask
    from allsky_core.geometry.planesweep import _edge_base_result, _edge_clouds, plane_maps, slope_grid

    max_zen = 70.0
    m2 = _cloud_mask(im2, cam, segmentation, max_zen, utc, position, sun_exclusion_deg)
    enu = np.array([[0.0, 0.0, 0.0], [-disp[0], -disp[1], 0.0]])
    qe, qn = slope_grid(cam, max_zen)
    mu0, mv0, val0 = plane_maps(cam, enu[0], 1.0, qe, qn)
    lab_map = cv2.remap(labels.astype(np.float32), mu0, mv0, cv2.INTER_NEAREST, borderValue=0.0).astype(int)
    lab_map[~val0] = 0
    hs = np.geomspace(150.0, 8000.0, 50)
    ref_soft = soft = None
    if subpixel:
        soft = [None, soft_cloud_mask(im2, m2)]
        ref_soft = np.where(val0, cv2.remap(soft_cloud_mask(im1, labels > 0), mu0, mv0, cv2.INTER_LINEAR,
                                            borderValue=0.0), 0.0)
    edge = _edge_clouds(lab_map, val0, [None, m2], [cam, cam], enu, qe, qn, hs, [station], labels, alt0,
                        far_cos=0.5, quantile=quantile, n_bootstrap=100, seed=0, ref_soft=ref_soft,
                        soft_masks=soft, frontier_cos=frontier_cos, elevation_trend=elevation_trend)
    if edge is None:
        return None
    est, _, clouds, _, scene, rejected = edge
    return _edge_base_result(
        "one_camera_tracking", est, clouds, scene,
        {"approach": "edge", "displacement_m": disp.tolist(), "n_clouds": int(labels.max()),
         "rejected_clouds": rejected},
    )


# -- the thesis's formula --------------------------------------------------------------------------


def thesis_inclination_map(height: int, width: int) -> np.ndarray:
    """The thesis's inclination map ``inc_ang`` [deg] (appendix A, lines 129-134).

    The cropped square image spans 180° along its diagonal, with equal angle
    per pixel, measured from the pixel ``round(res/2)`` (Matlab 1-based).
    """
    diag = math.hypot(height, width)
    dangle = 180.0 / diag
    x0 = np.arange(1, width + 1)[None, :] - _mround(width / 2)
    y0 = np.arange(1, height + 1)[:, None] - _mround(height / 2)
    return np.hypot(x0, y0) * dangle


def _mround(x):
    """Matlab's round: halves away from zero."""
    return int(math.floor(abs(x) + 0.5)) * (1 if x >= 0 else -1)


def _matlab_lookup(inclination_deg, u, v):
    # Matlab: inc_ang(round(y), round(x)) with 1-based x = u + 1, y = v + 1.
    h, w = inclination_deg.shape
    r, c = _mround(v + 1) - 1, _mround(u + 1) - 1
    if not (0 <= r < h and 0 <= c < w):
        raise BelowHorizonError(f"pixel ({u:g}, {v:g}) is outside the {w}x{h} inclination map")
    return float(inclination_deg[r, c])


def thesis_cldbase1(pixel_1, pixel_2, wind_speed_mps: float, dt_s: float, inclination_deg) -> float:
    """The thesis's one-camera cloud base, appendix B ``cldbase1`` (three cases), ported as written.

    Parameters
    ----------
    pixel_1, pixel_2 : sequence of float
        (u, v) of the same cloud feature in the first and second image [px]
        (0-based; converted to Matlab's 1-based coordinates).
    wind_speed_mps : float
        Wind speed ``v`` [m/s].
    dt_s : float
        Time between the images ``t`` [s].
    inclination_deg : ndarray of shape (H, W)
        Inclination (zenith-angle) map ``inc_ang`` [deg], e.g.
        :func:`thesis_inclination_map` or a calibrated zenith map.

    Returns
    -------
    float
        ``cld_base_ht`` [m] above the camera. The thesis assumes the cloud
        moves along the image's east-west axis at the wind speed; the result
        can be negative or meaningless when that does not hold.

    Raises
    ------
    InputError
        Δt = 0 or no wind.
    DegenerateGeometryError
        Equal inclination angles (the law-of-sines triangle is flat).
    """
    if not (np.isfinite(dt_s) and dt_s != 0):
        raise InputError(f"dt_s: expected a non-zero time between the images, got {dt_s!r}")
    if not (np.isfinite(wind_speed_mps) and wind_speed_mps > 0):
        raise InputError(f"wind_speed_mps: expected a positive wind speed, got {wind_speed_mps!r}")
    inc = np.asarray(inclination_deg, float)
    (u1, v1), (u2, v2) = pixel_1, pixel_2
    x1, x2 = u1 + 1, u2 + 1
    half = inc.shape[1] / 2
    i1 = _matlab_lookup(inc, u1, v1)
    i2 = _matlab_lookup(inc, u2, v2)
    s = math.sin
    rad = math.radians
    vt = wind_speed_mps * dt_s
    if x1 < half and x2 < half:
        den = s(rad(i1 - i2))
        if den == 0:
            raise DegenerateGeometryError("pixel_1/pixel_2: equal inclination angles on the same side")
        lth = vt * s(rad(90 - i1)) / den
        return lth * math.cos(rad(i2))
    if (x1 < half < x2) or (x1 > half > x2):
        den = s(rad(i1 + i2))
        if den == 0:
            raise DegenerateGeometryError("pixel_1/pixel_2: both points at the zenith")
        lth = vt * s(rad(90 - i1)) / den
        return lth * math.cos(rad(i2))
    den = s(rad(i2 - i1))
    if den == 0:
        raise DegenerateGeometryError("pixel_1/pixel_2: equal inclination angles on the same side")
    lth = vt * s(rad(90 - i2)) / den
    return lth * math.cos(rad(i1))
