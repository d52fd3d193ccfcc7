"""Cloud base from a network of three or more all-sky cameras.

The thesis (section 2.2.1.3) left networks as future work; Blum et al. (2021)
report that a network beats single pairs. Here the first station is the hub:
its SIFT features are matched to every other station (ratio test, spherical
epipolar check per pair, see :mod:`allsky_core.geometry.cloudbase_two`), and
every feature seen by K >= 2 stations is triangulated from all its K rays at
once by :func:`allsky_core.geometry.triangulate.triangulate_rays`. Per cloud of
the hub image the base is the lowest prominent mode of the triangulated
heights, as for a pair. The joint plane sweep over all stations
is :func:`allsky_core.geometry.planesweep.cloud_base_plane_sweep` with more
than two images.

References
----------
Blum, N. B. et al. (2021). Cloud height measurement by a network of all-sky
imagers. Atmos. Meas. Tech. 14, 5199-5224. doi:10.5194/amt-14-5199-2021
"""

from __future__ import annotations

import math

import numpy as np

from allsky_core.errors import InputError, NoDetectionError, NoOverlapError
from allsky_core.geometry._common import (
    DEFAULT_SEGMENTATION,
    as_position,
    check_baselines,
    check_station_lists,
    check_views,
    cloud_mask as _cloud_mask,
    label_clouds_or_raise,
    labels_at,
    representative_pixel,
    robust_location,
    station_names,
    stations_enu,
)
from allsky_core.geometry.cloudbase_two import _angle_per_px, ransac_epipolar
from allsky_core.geometry.features import refine_matches_lk, sift_matches
from allsky_core.geometry.results import CloudBaseResult, aggregate
from allsky_core.geometry.triangulate import triangulate_rays

__all__ = ["cloud_base_network"]


def cloud_base_network(
    images,
    calibrations,
    positions,
    *,
    stations=None,
    masks=None,
    segmentation: str = DEFAULT_SEGMENTATION,
    ratio: float = 0.8,
    epipolar_threshold_px: float = 1.5,
    max_miss_px: float = 3.0,
    base_statistic: str = "lower_mode",
    base_quantile: float = 0.25,
    max_zenith_deg: float = 80.0,
    min_angle_deg: float = 2.0,
    min_pixels: int = 20,
    split: str | None = None,
    min_points: int = 3,
    utc=None,
    sun_exclusion_deg: float = 20.0,
) -> CloudBaseResult:
    """Cloud-base altitude from features triangulated by every station that sees them.

    Parameters
    ----------
    images : sequence of ndarray, shape (H, W, 3)
        Simultaneous sRGB images; the first is the hub [DN].
    calibrations : sequence of Calibration or Camera
    positions : sequence of position
        GPS positions (latitude_deg, longitude_deg, altitude_m) [deg, deg, m].
    stations : sequence of str, optional
        Names; ``A, B, C, ...`` by default.
    masks : sequence of ndarray of bool, optional
        Cloud masks; by default :func:`allsky_core.cloudiness.segment`.
    ratio, epipolar_threshold_px, base_statistic, base_quantile, max_zenith_deg, min_angle_deg, min_pixels, min_points
        As in :func:`allsky_core.geometry.cloudbase_two.cloud_base_stereo_sparse`.
    split : {{'none', 'watershed'}}, optional
        Splitting of touching cloud regions (:func:`allsky_core.geometry._common.label_clouds`);
        ``None`` uses ``DEFAULT_SPLIT`` of that module [-].
    max_miss_px : float
        Points whose RMS miss distance exceeds this many pixels' worth of
        angle at their range are rejected [px].
    utc : str, optional
        Time of the (first) image, ISO 8601 UTC; when given, the circumsolar
        disc of ``sun_exclusion_deg`` is removed from the cloud masks (glare
        segments as cloud but has no parallax).
    sun_exclusion_deg : float
        Radius of that disc [deg].

    Returns
    -------
    CloudBaseResult
        ``method="network_sparse"``; diagnostics hold the count of points by
        number of rays and the pairs' inlier counts.

    Raises
    ------
    InputError
        Fewer than three stations or mismatched lists.
    DegenerateGeometryError
        Two stations at the same place.
    NoDetectionError, NoOverlapError
        As for a pair, when no feature is seen by two stations.
    """
    n = check_station_lists(images, calibrations, positions)
    if n < 3:
        raise InputError(f"images: a network needs at least 3 stations, got {n}")
    names = station_names(stations, n)
    cams, imgs = check_views(images, calibrations, [f"images[{i}]" for i in range(n)])
    check_baselines(positions)
    enu = stations_enu(positions)
    alt0 = as_position(positions[0])[2]
    if masks is None:
        masks = [_cloud_mask(im, c, segmentation, max_zenith_deg, utc, p, sun_exclusion_deg)
                 for im, c, p in zip(imgs, cams, positions)]
    labels, n_clouds = label_clouds_or_raise(masks[0], min_pixels, "images[0]", split=split)
    cz = math.cos(math.radians(max_zenith_deg))
    seen: dict = {}  # hub pixel -> {station index: pixel}
    pair_inliers = {}
    for k in range(1, n):
        try:
            m = sift_matches(imgs[0], imgs[k], labels > 0, masks[k], ratio=ratio)
        except NoDetectionError:
            pair_inliers[names[k]] = 0
            continue
        m = refine_matches_lk(imgs[0], imgs[k], m)
        da, va = cams[0].unproject(m.pixels_a)
        dk, vk = cams[k].unproject(m.pixels_b)
        ok = va & vk & (da[:, 2] > cz) & (dk[:, 2] > cz)
        if ok.sum() < 1:
            pair_inliers[names[k]] = 0
            continue
        idx = np.flatnonzero(ok)
        thr = epipolar_threshold_px * _angle_per_px(cams[0], da[idx])
        inl, _, _ = ransac_epipolar(da[idx], dk[idx], enu[k] - enu[0], thr)
        ang = np.arccos(np.clip(np.sum(da[idx] * dk[idx], axis=-1), -1, 1))
        good = idx[inl & (ang > math.radians(min_angle_deg))]
        pair_inliers[names[k]] = int(good.size)
        for i in good:
            key = (float(m.pixels_a[i, 0]), float(m.pixels_a[i, 1]))
            seen.setdefault(key, {})[k] = m.pixels_b[i]
    if not seen:
        raise NoOverlapError("images: no feature of the first station is matched in any other station")
    keys = list(seen)
    pix_a = np.array(keys, float)
    groups: dict = {}
    for i, key in enumerate(keys):
        groups.setdefault(tuple(sorted(seen[key])), []).append(i)
    pts = np.full((len(keys), 3), np.nan)
    miss = np.full(len(keys), np.nan)
    nrays = np.zeros(len(keys), int)
    for sts, idx in groups.items():
        idx = np.array(idx)
        dirs = [cams[0].unproject(pix_a[idx])[0]]
        for k in sts:
            dirs.append(cams[k].unproject(np.array([seen[keys[i]][k] for i in idx]))[0])
        o = np.array([enu[0]] + [enu[k] for k in sts])
        d = np.stack(dirs)
        p, ms = triangulate_rays(o, d)
        # reject rays behind a camera
        front = np.all(np.sum((p[None] - o[:, None]) * d, axis=-1) > 0, axis=0)
        rng = np.linalg.norm(p - enu[0], axis=-1)
        ok = front & (ms < max_miss_px * _angle_per_px(cams[0], d[0]) * rng) & (p[:, 2] > enu[0, 2])
        pts[idx[ok]] = p[ok]
        miss[idx[ok]] = ms[ok]
        nrays[idx[ok]] = len(sts) + 1
    good = np.isfinite(pts[:, 2])
    if good.sum() < min_points:
        raise NoDetectionError(f"images: {int(good.sum())} features triangulated consistently; expected at least {min_points}")
    h = pts[good, 2]
    lab_of = labels_at(labels, pix_a[good], cams[0])
    kw = dict(statistic=base_statistic, quantile=base_quantile, station_altitude_m=alt0)
    clouds = []
    for c in range(1, n_clouds + 1):
        sel = lab_of == c
        if sel.sum() < min_points:
            continue
        med, _ = robust_location(h[sel])
        clouds.append(aggregate(h[sel], cloud=f"{names[0]}:{c}", pixel=representative_pixel(labels, c),
                                diagnostics={"median_height_m": med, "median_miss_m": float(np.median(miss[good][sel])),
                                             "mean_rays": float(np.mean(nrays[good][sel]))}, **kw))
    med, _ = robust_location(h)
    scene = aggregate(h, cloud="scene", pixel=representative_pixel(labels, 1),
                      diagnostics={"median_height_m": med, "median_miss_m": float(np.median(miss[good]))}, **kw)
    counts = {int(k): int(np.sum(nrays[good] == k)) for k in np.unique(nrays[good])}
    return CloudBaseResult(
        method="network_sparse",
        scene=scene,
        clouds=tuple(clouds),
        points_enu_m=pts[good],
        residuals=miss[good],
        n_matches=len(keys),
        n_inliers=int(good.sum()),
        diagnostics={"stations": "+".join(names), "points_by_rays": counts, "pair_inliers": pair_inliers,
                     "base_statistic": base_statistic, "base_quantile": base_quantile},
    )
