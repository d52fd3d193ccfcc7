"""Dense cloud base by plane sweep: reproject the views onto horizontal planes, maximise ZNCC.

For a candidate height h, every station's image is resampled (``cv2.remap``)
onto the same grid of the horizontal plane ``up = h``; at the cloud base the
resampled images agree. The grid is uniform in the ground slope
``q = (east, north) / h`` seen from the first station, so the first station's
map does not change with h and only the others are resampled. The score is
the mean local zero-mean normalised cross-correlation (ZNCC, window of
``window_px``) over map pixels that are cloud in the first station's image,
textured in both maps and inside both views. A coarse log-spaced sweep finds
the peak, a fine sweep around it and a parabola through the three best fine
scores refine it, per cloud and for the scene. The uncertainty is the
bootstrap spread of the peak over map tiles of ``tile_px``.

Default ``target="edge"`` (isolated clouds): on rendered cumulus the interior
of the base carries almost no texture (a smooth brightness gradient, ZNCC
curves flat within 0.1 over +-15 % of height) and ZNCC locks onto the
silhouette, formed by the sides: 10-13 % high. The far outline of a cloud
(outward normal facing away from every station) is the base's edge in all
views, so the sweep compares the reprojected cloud MASKS there: per far-edge
map pixel, the height minimising the local mask mismatch (5 px box of
``|mask_A - mask_B(h)|``, log-spaced fine sweep, parabola), then a lower
quantile (0.05) of the heights of the along-baseline pixels (below; the
rounded base edge lies some 2-4 % above the flat base; the base is the
lowest consistent height). The masks are
grey-level near their outline (``subpixel=True``,
:func:`~allsky_core.geometry._common.soft_cloud_mask`): a binary outline
moves in whole pixels, which at 128-256 px is several per cent of the
parallax of a cloud a few kilometres away (box clouds at 128 px: 6-14 %
low with binary outlines, 1-4 % with grey-level ones). The quantile was
chosen on the rendered benchmark (``bench/bench_geometry.py``, both of its
cloud sets) after the change to grey-level outlines. On a continuous
textured layer this target is wrong (far outlines are random there): use
``target="base"``.

Only along-baseline pixels enter that quantile (``frontier_cos=0.8``: the
outline normal on the map within 37 deg of the baseline; the parameter and
the ``n_frontier`` diagnostic keep their first names, but these pixels are
not frontier points). A change of height moves the other view's map along
the baseline, so there an offset ``d`` between the two outlines (in ground
slope) gives the smallest height error, ``d h / |n . b|``. Two views'
silhouettes meet on the surface only at frontier points, where the
surface's tangent plane holds the baseline (Cipolla & Giblin 2000, ch. 6);
on a horizontal plane every epipolar line runs parallel to the baseline, so
the frontier points are where the outline normal is PERPENDICULAR to it,
where the height is worst conditioned. On the along-baseline pixels the two
outlines are different contour generators, and on a convex cloud their
heights err in opposite directions on its two sides
(``bench/bench_frontier.py --sphere``: a 300 m sphere centred 1500 m up,
stations 500 m apart: -25 to +25 m, 0 at the frontier points). On the
benchmark's volume clouds at 3000 m the per-pixel heights on outline arcs
50-70 deg off the baseline were 10-25 % low (the -13 % orthographic outlier)
and a plain lower quantile of all pixels ran low at 3000 m and high at
500-1500 m. The along-baseline heights are tight (about 4 % spread); their
low quantile takes the side that errs low, below the frontier heights, which
on the undercut base edge lie above the base (``bench/bench_frontier.py``:
+0.4 to +4.5 %): on the default cumulus the two offsets partly cancel (the
estimate 0 to +5 %, +2 % on average, on the benchmark's 48 clouds), on a
square edge they do not (``bench/bench_base_shape.py``: volume clouds
-5.6 % at ``base_rounding`` 0). The spread of the far-outline heights (MAD)
is added to the bootstrap sigma. A cloud with too few along-baseline pixels
(one between the stations in the baseline direction: its common far outline
runs along the baseline, and holds its frontier point) falls back to all
its far-outline pixels weighted by their precision.

A mask ends where its segmented view does (``max_zenith_deg``, the circumsolar disc of
``sun_exclusion_deg``): a cloud cut there has an outline that is not its edge, seen in the same
direction from every station, so it matches best at the top of the sweep. On the real WAHRSIS
pair (101 m baseline, half the sky one merged region) such outlines carried per-cloud bases of
5.3-6.0 km, at or next to the sweep's 8 km limit, beside 0.6-1.7 km for the same region's real
edges. Far-outline pixels whose cost window reaches beyond the first view's segmented view are
left out, and a cost is taken only where the other view's segmented view covers the window.
A coarse peak whose parallax lies within :data:`MIN_SHIFT_PX` (half a map pixel) of a sweep
limit's is not resolved from that limit and counts as ``at_sweep_limit`` (at 101 m on a 400 px map of
70 deg the parallax from 5.3 to 8 km is under half a pixel).

``elevation_trend=True`` (off by default) models that rise: a cumulus base
edge is undercut (spheres cut by the flat base), and a ray at elevation e
grazes a sphere of radius R centred z_c above the base at ``z_c - R cos e``
above it, or at the base corner when that is below 0, so along the outline
the height can only come down toward low elevations. The along-baseline
heights are fitted against ``cos e`` by a line whose slope is clamped to
<= 0 (:func:`_trend_quantile`) and the quantile is taken at the arc's
lowest-elevation end. On the benchmark (height above the station, median
|rel. error|, bench / validation) 0.027 / 0.018 -> 0.025 / 0.014, mean error
+2.9 / +1.5 -> +2.6 / +0.9 %, 95 % intervals 43 -> 42 of 48, but the bench
volume clouds went 0.021 -> 0.026: a frontier arc spans only 2-8 deg of
elevation, too little to reach the base corner, so the gain is within the
scatter of 24 clouds and the default stays off.

With more than two stations the score is the mean ZNCC of every other
station's map against the first's (a joint sweep for a network).

References
----------
Collins, R. T. (1996). A space-sweep approach to true multi-image matching.
CVPR 1996, 358-363. doi:10.1109/CVPR.1996.517097
Cipolla, R., Giblin, P. (2000). Visual Motion of Curves and Surfaces.
Cambridge University Press (frontier points: ch. 6).
Thesis (seed 000), section 2.2.2 (geo-referencing onto the cloud-base plane).
"""

from __future__ import annotations

import math
import warnings

import cv2
import numpy as np

from allsky_core.errors import InputError, NoOverlapError
from allsky_core.geometry._common import (
    DEFAULT_SEGMENTATION,
    as_position,
    check_baselines,
    check_station_lists,
    check_views,
    cloud_mask as _cloud_mask,
    label_clouds_or_raise,
    mask_or_segment,
    representative_pixel,
    segmented_view,
    station_names,
    stations_enu,
    to_gray_u8,
    smooth,
    soft_cloud_mask,
)
from allsky_core.geometry.results import CloudBaseEstimate, CloudBaseResult, lower_mode

#: A coarse far-outline peak whose parallax lies within this of a sweep limit's is not resolved
#: from that limit [map px]: a shift under half a pixel need not move a binary outline's pixels
#: at all. (1 px, tried first, rejected a correct 3 km base over a 101 m pair at 128 px, whose
#: parallax is 0.9 px from the 8 km limit's; the grey-level fine sweep resolves it.)
MIN_SHIFT_PX = 0.5

__all__ = ["slope_grid", "plane_maps", "plane_maps_many", "zncc_map", "cloud_base_plane_sweep"]


def slope_grid(camera, max_zenith_deg: float = 70.0, oversample: float = 1.0, max_px: int = 400):
    """Ground-slope grid q = tan θ (sin φ, cos φ) covering the view up to ``max_zenith_deg``.

    Row 0 is north, column 0 is west (a north-up map).

    Returns
    -------
    qe, qn : ndarray of shape (M, M)
        East and north ground slope of each map pixel [-].
    """
    lens = camera.lens
    ang_px = 1.0 / float(lens.radius(1e-3) / 1e-3)  # angle per pixel at the zenith [rad]
    qmax = math.tan(math.radians(max_zenith_deg))
    n = int(min(max_px, max(16, math.ceil(2 * qmax / (ang_px / oversample)))))
    q = np.linspace(-qmax, qmax, n)
    qe, qn = np.meshgrid(q, q[::-1])
    return qe, qn


def plane_maps(camera, station_enu_m, height_m: float, qe, qn, origin_enu_m=(0.0, 0.0, 0.0)):
    """``cv2.remap`` maps from a plane grid to a camera's image.

    The map pixel (i, j) is the plane point ``origin + h (qe, qn, 1)``, with
    ``h = height_m - origin_up``; its pixel in the camera at ``station_enu_m``
    is returned.

    Returns
    -------
    map_u, map_v : ndarray of float32
        Source pixel (u, v) for each map pixel [px]; -1e6 where invalid.
    valid : ndarray of bool
        Inside the camera's view and above it.
    """
    o = np.asarray(origin_enu_m, float)
    s = np.asarray(station_enu_m, float)
    h = height_m - o[2]
    p = np.stack([o[0] + h * qe - s[0], o[1] + h * qn - s[1], np.full_like(qe, height_m - s[2])], axis=-1)
    pix, valid = camera.project(p)
    valid &= p[..., 2] > 0
    mu = np.where(valid, pix[..., 0], -1e6).astype(np.float32)
    mv = np.where(valid, pix[..., 1], -1e6).astype(np.float32)
    return mu, mv, valid


def plane_maps_many(camera, station_enu_m, heights_m, qe, qn, origin_enu_m=(0.0, 0.0, 0.0), max_points: int = 1_000_000):
    """:func:`plane_maps` for several heights at once: arrays of shape ``(len(heights_m),) + qe.shape``.

    The same arithmetic element by element as one :func:`plane_maps` call per height (the
    values are identical); the heights are projected in batches of at most ``max_points``
    map points, which saves the per-call overhead on small grids.
    """
    o = np.asarray(origin_enu_m, float)
    s = np.asarray(station_enu_m, float)
    hs = np.asarray(heights_m, float).reshape(-1)
    shape = (hs.size,) + np.shape(qe)
    mu = np.empty(shape, np.float32)
    mv = np.empty(shape, np.float32)
    valid = np.empty(shape, bool)
    step = max(1, int(max_points // max(np.size(qe), 1)))
    ex = (slice(None),) + (None,) * np.ndim(qe)
    for i in range(0, hs.size, step):
        hb = hs[i : i + step]
        h = (hb - o[2])[ex]
        up = np.broadcast_to((hb - s[2])[ex], (hb.size,) + np.shape(qe))
        p = np.stack([o[0] + h * qe - s[0], o[1] + h * qn - s[1], up], axis=-1)
        pix, val = camera.project(p)
        val &= p[..., 2] > 0
        mu[i : i + step] = np.where(val, pix[..., 0], -1e6)
        mv[i : i + step] = np.where(val, pix[..., 1], -1e6)
        valid[i : i + step] = val
    return mu, mv, valid


def _band(mask, reach_px: int):
    """The map pixels within ``reach_px`` (a square) of a mask's pixels."""
    k = np.ones((2 * reach_px + 1, 2 * reach_px + 1), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), k).astype(bool)


def _plane_maps_in(camera, station_enu_m, height_m, qe, qn, band=None):
    """:func:`plane_maps` computed on the pixels of ``band`` only (all of them when None).

    Elsewhere the maps are -1e6 (cv2.remap's border) and ``valid`` is False; on the band the
    values are those of :func:`plane_maps` over the whole grid.
    """
    if band is None:
        return plane_maps(camera, station_enu_m, height_m, qe, qn)
    return _fill_band(plane_maps(camera, station_enu_m, height_m, qe[band], qn[band]), band)


def _fill_band(maps, band):
    """Full-window maps from their values on ``band``: -1e6 (outside the view) and not valid elsewhere."""
    mu = np.full(band.shape, -1e6, np.float32)
    mv = np.full(band.shape, -1e6, np.float32)
    val = np.zeros(band.shape, bool)
    mu[band], mv[band], val[band] = maps
    return mu, mv, val


def zncc_map(a, b, window_px: int = 7, eps: float = 1e-3):
    """Local zero-mean normalised cross-correlation of two float images, and the local std of each."""
    k = (window_px, window_px)
    ma = cv2.boxFilter(a, -1, k)
    mb = cv2.boxFilter(b, -1, k)
    va = cv2.boxFilter(a * a, -1, k) - ma * ma
    vb = cv2.boxFilter(b * b, -1, k) - mb * mb
    cov = cv2.boxFilter(a * b, -1, k) - ma * mb
    sa = np.sqrt(np.maximum(va, 0))
    sb = np.sqrt(np.maximum(vb, 0))
    return cov / (sa * sb + eps), sa, sb


def _parabola_peak(x, y):
    if not np.any(np.isfinite(y)):
        return math.nan, False
    i = int(np.nanargmax(y))
    if i == 0 or i == len(y) - 1 or not np.all(np.isfinite(y[i - 1 : i + 2])):
        return float(x[i]), False
    y0, y1, y2 = y[i - 1 : i + 2]
    x0, x1, x2 = x[i - 1 : i + 2]
    den = y0 - 2 * y1 + y2
    if den >= 0:
        return float(x1), False
    # equally spaced in log(h)
    t = 0.5 * (y0 - y2) / den
    lx = np.log(x1) + t * (np.log(x2) - np.log(x0)) / 2
    return float(np.exp(lx)), True


def _combine_clouds(clouds, pooled, alt0):
    """Scene estimate: median of the per-cloud heights weighted by their scored pixels."""
    h = np.array([c.height_m for c in clouds])
    w = np.array([max(c.n_points, 1) for c in clouds], float)
    sg = np.array([c.sigma_m if np.isfinite(c.sigma_m) else np.nan for c in clouds])
    order = np.argsort(h)
    cw = np.cumsum(w[order]) / w.sum()
    med = float(h[order][np.searchsorted(cw, 0.5)])
    spread = float(np.sum(w * np.abs(h - med)) / w.sum() * 1.2533) if h.size > 1 else clouds[0].spread_m
    with np.errstate(invalid="ignore"):
        sigma = float(1.2533 * np.sqrt(np.nansum((w * sg) ** 2)) / w.sum()) if np.any(np.isfinite(sg)) else math.nan
    if h.size == 1:
        sigma = clouds[0].sigma_m
    return CloudBaseEstimate(
        cloud="scene", pixel=clouds[int(np.argmax(w))].pixel, altitude_m=med + alt0, height_m=med,
        sigma_m=sigma, spread_m=spread, ci95=(med + alt0 - 1.96 * sigma, med + alt0 + 1.96 * sigma),
        n_points=int(w.sum()),
        diagnostics={"n_clouds": int(h.size), "pooled_height_m": pooled.height_m, "combined": "weighted_median"},
    )


def cloud_base_plane_sweep(
    images,
    calibrations,
    positions,
    *,
    stations=None,
    mask=None,
    segmentation: str = DEFAULT_SEGMENTATION,
    heights_m=None,
    min_height_m: float = 150.0,
    max_height_m: float = 8000.0,
    n_coarse: int = 50,
    n_fine: int = 15,
    max_zenith_deg: float = 70.0,
    window_px: int = 9,
    smooth_px: float = 1.0,
    target: str = "edge",
    edge_quantile: float | None = 0.05,
    far_cos: float = 0.5,
    min_texture: float = 2.0,
    tile_px: int = 24,
    min_pixels: int = 20,
    split: str | None = None,
    min_overlap_px: int = 50,
    max_map_px: int = 400,
    n_bootstrap: int = 100,
    seed: int = 0,
    utc=None,
    sun_exclusion_deg: float = 20.0,
    subpixel: bool = True,
    frontier_cos: float | None = 0.8,
    elevation_trend: bool = False,
) -> CloudBaseResult:
    """Cloud-base altitude by plane sweep over two or more stations.

    Parameters
    ----------
    images : sequence of ndarray, shape (H, W, 3)
        Simultaneous sRGB images, the first is the reference station [DN].
    calibrations : sequence of Calibration or Camera
        Their cameras.
    positions : sequence of position
        GPS positions (latitude_deg, longitude_deg, altitude_m) [deg, deg, m].
    stations : sequence of str, optional
        Station names (labels); ``A, B, C, ...`` by default.
    mask : ndarray of bool, optional
        Cloud pixels of the first image; by default :func:`allsky_core.cloudiness.segment`.
    segmentation : str
        Segmentation method when ``mask`` is None.
    heights_m : array_like, optional
        Candidate heights above the first station for the coarse sweep [m];
        by default ``n_coarse`` log-spaced from ``min_height_m`` to ``max_height_m``.
    n_fine : int
        Heights of the fine sweep between the coarse neighbours of the peak [-].
    max_zenith_deg : float
        Extent of the map around the first station [deg].
    window_px : int
        ZNCC window [map px].
    target : str
        ``"edge"`` (default): far-outline mask sweep for isolated clouds
        (module notes); falls back to ``"base"`` when no cloud has a far
        outline; ``"base"``: ZNCC sweep leaving out the near outline of each cloud (map
        pixels within ``window_px`` of the outline on the side facing a
        station): the near outline is formed by the sides and tops, which lie
        higher, while the far outline is the base edge in all views and the
        interior is mostly base seen from below; ``"all"``: the whole cloud.
    edge_quantile : float or None
        Quantile of the per-pixel far-outline heights (``target="edge"``) of
        the along-baseline pixels (``frontier_cos``); None: the lower mode
        (:func:`~allsky_core.geometry.results.lower_mode`). 0.05 was chosen
        on the benchmark's bench clouds with ``frontier_cos=0.8``; with
        ``frontier_cos=None`` the previous setting was 0.2 [-].
    far_cos : float
        A far-outline pixel's outward normal makes an angle with the
        direction from every station whose cosine exceeds this [-].
    smooth_px : float
        Gaussian smoothing of the resampled maps, the same for every station
        (pixel noise of renders and sensors is not shared between stations;
        smoothing the fisheye images instead would blur the plane
        differently in each view and bias the peak) [map px].
    min_texture : float
        Smallest local standard deviation, in grey levels, for a map pixel to count [DN].
    tile_px : int
        Tile size for the bootstrap uncertainty [map px].
    min_pixels, min_overlap_px : int
        Smallest cloud region [image px]; fewest scored map pixels [map px].
    split : {{'none', 'watershed'}}, optional
        Splitting of touching cloud regions (:func:`allsky_core.geometry._common.label_clouds`);
        ``None`` uses ``DEFAULT_SPLIT`` of that module [-].
    max_map_px : int
        Largest map side [px].
    utc : str, optional
        Time of the (first) image, ISO 8601 UTC; when given, the circumsolar
        disc of ``sun_exclusion_deg`` is removed from the cloud masks (glare
        segments as cloud but has no parallax).
    sun_exclusion_deg : float
        Radius of that disc [deg].
    subpixel : bool
        ``target="edge"``: compare grey-level (sub-pixel) outlines instead of
        binary masks (module notes).
    frontier_cos : float or None
        ``target="edge"``: use the far-outline pixels whose outline normal
        on the map makes an angle with the baseline whose |cos| exceeds this
        (along-baseline pixels, not frontier points despite the name; module notes), and add the spread of the
        outline heights to each cloud's sigma; None: every far-outline pixel
        and the bootstrap sigma alone (the previous behaviour) [-].
    elevation_trend : bool
        ``target="edge"`` with along-baseline pixels: model the outline height
        against the cosine of the ray elevation with a non-increasing line
        (the tangent point on a rounded base edge comes down toward low
        elevations, :func:`_trend_quantile`) and take the quantile at the
        arc's lowest-elevation end instead of the plain quantile [-].

    Returns
    -------
    CloudBaseResult
        ``method="plane_sweep"``; ``diagnostics["heights_m"]`` and
        ``["score"]`` hold the scene's coarse score curve. With ``target="edge"``
        each cloud's ``diagnostics`` holds ``median_height_m`` and
        ``median_altitude_m``, the median height (above the first station) and
        altitude of its far outline, for
        :func:`~allsky_core.geometry.georef.locate_clouds`' ``outline_altitude_m``.

    Raises
    ------
    InputError
        Fewer than two stations, or mismatched lists.
    ImageShapeError
        An image does not match its calibration.
    DegenerateGeometryError
        Two stations at the same position.
    NoDetectionError
        No cloud in the reference image.
    NoOverlapError
        No cloud pixel is seen by the other stations.
    """
    n = check_station_lists(images, calibrations, positions)
    if n < 2:
        raise InputError(f"images: expected at least 2 stations for a plane sweep, got {n}")
    cams, imgs = check_views(images, calibrations, [f"images[{i}]" for i in range(n)])
    enu = stations_enu(positions)
    check_baselines(positions)  # raises on a zero baseline
    alt0 = as_position(positions[0])[2]
    names = station_names(stations, n)
    m0 = mask_or_segment(mask, imgs[0], cams[0], segmentation, max_zenith_deg, utc, positions[0], sun_exclusion_deg)
    labels, n_clouds = label_clouds_or_raise(m0, min_pixels, "images[0]", split=split)
    grays = [to_gray_u8(im).astype(np.float32) for im in imgs]
    qe, qn = slope_grid(cams[0], max_zenith_deg, max_px=max_map_px)
    # reference map: independent of height
    mu0, mv0, val0 = plane_maps(cams[0], enu[0], 1.0, qe, qn)
    ref = smooth(cv2.remap(grays[0], mu0, mv0, cv2.INTER_LINEAR, borderValue=0.0), smooth_px)
    lab_map = cv2.remap(labels.astype(np.float32), mu0, mv0, cv2.INTER_NEAREST, borderValue=0.0).astype(int)
    lab_map[~val0] = 0
    if target not in ("edge", "base", "all"):
        raise InputError(f"target: expected 'edge', 'base' or 'all', got {target!r}")
    if edge_quantile is not None and not 0.0 < edge_quantile < 1.0:
        raise InputError(f"edge_quantile: expected a quantile in (0, 1), got {edge_quantile!r}")
    if target == "edge":
        res = _edge_result(imgs, cams, enu, positions, names, labels, lab_map, val0, qe, qn, alt0,
                           segmentation=segmentation, max_zenith_deg=max_zenith_deg, utc=utc,
                           sun_exclusion_deg=sun_exclusion_deg, heights_m=heights_m, min_height_m=min_height_m,
                           max_height_m=max_height_m, n_coarse=n_coarse, far_cos=far_cos,
                           quantile=edge_quantile, min_overlap_px=min_overlap_px, n_bootstrap=n_bootstrap,
                           seed=seed, subpixel=subpixel, frontier_cos=frontier_cos,
                           elevation_trend=elevation_trend)
        if res is not None:
            return res
        target = "base"  # too little far outline: fall back to the ZNCC sweep

    def score_maps(height, box=None):
        sl = (slice(None), slice(None)) if box is None else box
        zs, ws = [], []
        for k in range(1, len(imgs)):
            mu, mv, val = plane_maps(cams[k], enu[k], height, qe[sl], qn[sl])
            other = smooth(cv2.remap(grays[k], mu, mv, cv2.INTER_LINEAR, borderValue=0.0), smooth_px)
            z, sa, sb = zncc_map(ref[sl], other, window_px)
            w = val0[sl] & val & (sa > min_texture) & (sb > min_texture) & (lab_map[sl] > 0)
            zs.append(np.where(w, z, 0.0))
            ws.append(w)
        return np.mean(zs, axis=0), np.sum(ws, axis=0)

    hs = _sweep_heights(heights_m, min_height_m, max_height_m, n_coarse)
    # Regions: each cloud's map pixels (rows, cols, ground slopes); the scene is their union.
    horiz = enu[:, :2] - enu[0, :2]
    from scipy import ndimage

    edge_dist = ndimage.distance_transform_edt(lab_map > 0)
    regions = []
    for k in range(1, n_clouds + 1):
        rr, cc = np.nonzero(lab_map == k)
        if rr.size:
            q = np.stack([qe[rr, cc], qn[rr, cc]], axis=-1)
            regions.append((f"{names[0]}:{k}", k, rr, cc, q, q.mean(axis=0)))
    if regions:
        regions.insert(0, ("scene", 1, np.concatenate([r[2] for r in regions]), np.concatenate([r[3] for r in regions]),
                           np.concatenate([r[4] for r in regions]), None))
        # the scene's "far" test is done per cloud: keep each pixel's own cloud centroid
        regions[0] = regions[0][:5] + (np.concatenate([np.repeat(r[5][None], r[2].size, 0) for r in regions[1:]]),)
    else:
        raise NoOverlapError("images[0]: no cloud pixel inside the map")

    prepared = {}

    def select(reg, h):
        """Pixels of a region used at height h: all, or (target='base') the part facing away from every station."""
        _, _, rr, cc, q, c = reg
        if target == "all":
            return np.ones(rr.size, bool)
        key = id(reg)
        if key not in prepared:  # the parts that do not depend on h, once per region
            cb = np.broadcast_to(c, q.shape)
            dq = q - cb
            prepared[key] = (edge_dist[rr, cc] > window_px, cb[:, 0], cb[:, 1], dq[:, 0], dq[:, 1])
        interior, cx, cy, dqx, dqy = prepared[key]
        keep = np.ones(rr.size, bool)
        for k in range(len(imgs)):
            qk = horiz[k] / max(h - enu[k, 2], 1e-6)
            ax = cx - qk[0]
            ay = cy - qk[1]
            far = dqx * ax + dqy * ay > 0
            keep &= far | (np.hypot(ax, ay) < 1e-9)
        return keep | interior

    coarse = np.full((len(regions), hs.size), np.nan)
    counts = np.zeros((len(regions), hs.size))
    for j, h in enumerate(hs):
        z, w = score_maps(h)
        for r, reg in enumerate(regions):
            rr, cc = reg[2], reg[3]
            sel = select(reg, h) & (w[rr, cc] > 0)
            counts[r, j] = sel.sum()
            if sel.any():
                coarse[r, j] = z[rr[sel], cc[sel]].mean()
    if np.nanmax(counts[0]) < min_overlap_px:
        raise NoOverlapError(
            f"images: at most {int(np.nanmax(counts[0]))} textured cloud map pixels are seen by every station; "
            f"expected at least {min_overlap_px} (the views do not overlap)"
        )
    # tiles for the bootstrap
    tile_w = qe.shape[1] // tile_px + 1
    rng = np.random.default_rng(seed)
    estimates = []
    for r, reg in enumerate(regions):
        name, k, rr, cc = reg[:4]
        if r > 0 and (np.nanmax(counts[r]) < min_overlap_px or not np.any(np.isfinite(coarse[r]))):
            continue
        sc = np.where(counts[r] >= min(min_overlap_px, np.nanmax(counts[r])), coarse[r], np.nan)
        if not np.any(np.isfinite(sc)):
            continue
        i = int(np.nanargmax(sc))
        lo, hi = hs[max(i - 1, 0)], hs[min(i + 1, hs.size - 1)]
        fine_h = np.geomspace(lo, hi, n_fine)
        pad = window_px
        r0, c0 = max(rr.min() - pad, 0), max(cc.min() - pad, 0)
        box = (slice(r0, rr.max() + pad + 1), slice(c0, cc.max() + pad + 1))
        tile_of = (rr // tile_px) * tile_w + cc // tile_px
        tiles = np.unique(tile_of)
        tid = np.searchsorted(tiles, tile_of)
        tile_sums = np.zeros((tiles.size, n_fine))
        tile_cnt = np.zeros((tiles.size, n_fine))
        for j, h in enumerate(fine_h):
            z, w = score_maps(h, box)
            sel = select(reg, h) & (w[rr - r0, cc - c0] > 0)
            tile_sums[:, j] = np.bincount(tid[sel], weights=z[rr[sel] - r0, cc[sel] - c0], minlength=tiles.size)
            tile_cnt[:, j] = np.bincount(tid[sel], minlength=tiles.size)

        def peak(ts, tc):
            with np.errstate(invalid="ignore", divide="ignore"):
                y = ts.sum(0) / tc.sum(0)
            return _parabola_peak(fine_h, y)

        h_best, refined = peak(tile_sums, tile_cnt)
        boots = []
        if tiles.size >= 3:
            for _ in range(n_bootstrap):
                pick = rng.integers(0, tiles.size, tiles.size)
                boots.append(peak(tile_sums[pick], tile_cnt[pick])[0])
        boots = np.asarray(boots, float)
        boots = boots[np.isfinite(boots)]
        sigma = float(np.std(boots, ddof=1)) if boots.size >= 2 else math.nan
        used = tile_cnt.sum(1) > 0
        with np.errstate(invalid="ignore", divide="ignore"):
            per_tile = fine_h[np.argmax(np.where(tile_cnt[used] > 0, tile_sums[used] / np.maximum(tile_cnt[used], 1), -np.inf), axis=1)]
        spread = float(np.median(np.abs(per_tile - np.median(per_tile))) * 1.4826) if per_tile.size else math.nan
        with np.errstate(invalid="ignore", divide="ignore"):
            fine_curve = tile_sums.sum(0) / tile_cnt.sum(0)
        estimates.append(CloudBaseEstimate(
            cloud=name,
            pixel=tuple(representative_pixel(labels, k)),
            altitude_m=h_best + alt0,
            height_m=h_best,
            sigma_m=sigma,
            spread_m=spread,
            ci95=(h_best + alt0 - 1.96 * sigma, h_best + alt0 + 1.96 * sigma),
            n_points=int(tile_cnt.sum(0).max()),
            diagnostics={"peak_zncc": float(np.nanmax(fine_curve)) if np.any(np.isfinite(fine_curve)) else math.nan,
                         "refined": refined, "n_tiles": int(used.sum()), "coarse_peak_m": float(hs[i]),
                         "at_sweep_limit": bool(i == 0 or i == hs.size - 1), "target": target},
        ))
    if not estimates or estimates[0].cloud != "scene":
        raise NoOverlapError("images: no overlapping textured cloud pixels at any candidate height")
    pooled = estimates[0]
    clouds = [e for e in estimates[1:] if np.isfinite(e.height_m) and not e.diagnostics["at_sweep_limit"]]
    rejected = [e.cloud for e in estimates[1:] if e not in clouds]
    scene = _combine_clouds(clouds, pooled, alt0) if clouds else pooled
    return CloudBaseResult(
        method="plane_sweep",
        scene=scene,
        clouds=tuple(clouds),
        points_enu_m=np.zeros((0, 3)),
        residuals=np.zeros(0),
        n_matches=int(np.nanmax(counts[0])),
        n_inliers=int(estimates[0].n_points),
        diagnostics={"stations": "+".join(names), "heights_m": hs, "score": coarse[0],
                     "map_px": int(qe.shape[0]), "stations_enu_m": enu.tolist(),
                     "pooled_height_m": pooled.height_m, "rejected_clouds": rejected},
    )


def _outward_normals(mask, sigma_px: float = 1.5):
    """Unit outward normal (east, north) of a map mask's outline, and the gradient magnitude [1/px].

    The map is north-up (row 0 north, column 0 west), so east = +column and north = -row.
    """
    f = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), sigma_px)
    gy, gx = np.gradient(f)
    g = np.hypot(gx, gy) + 1e-9
    return -gx / g, gy / g, g


def _log_parabola(hs, cost):
    """Per-column sub-grid minimum of cost curves (rows = log-spaced heights hs)."""
    i = np.argmin(cost, axis=0)
    n = hs.size
    ok = (i > 0) & (i < n - 1)
    j = np.clip(i, 1, n - 2)
    cols = np.arange(cost.shape[1])
    y0, y1, y2 = cost[j - 1, cols], cost[j, cols], cost[j + 1, cols]
    den = y0 - 2 * y1 + y2
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(den > 0, 0.5 * (y0 - y2) / den, 0.0)
    t = np.clip(t, -0.5, 0.5)
    lh = np.log(hs)
    step = (lh[-1] - lh[0]) / (n - 1)
    out = np.exp(lh[j] + t * step)
    return np.where(ok, out, np.nan), cost[i, cols]


def _weighted_quantile(values, weights, q: float) -> float:
    """Quantile ``q`` of ``values`` with ``weights`` (midpoints of the cumulative weight, linear between) [unit of values]."""
    v = np.asarray(values, float)
    w = np.asarray(weights, float)
    o = np.argsort(v)
    v, w = v[o], w[o]
    c = (np.cumsum(w) - 0.5 * w) / w.sum()
    return float(np.interp(q, c, v))


def _outline_precision(cams, k, enu, h_c, qe, qn, sl, ri, ci, ne, nn, mu0, mv0):
    """Per-pixel weight of a far-outline height, and the |cos| of its outline normal to the baseline.

    Changing the plane height by d(log h) moves station k's outline on the
    map by ``b d(log h) / h`` (``b`` the horizontal baseline, ``h`` the
    height above station k): along the outline normal ``n`` that is
    ``|n . b| / h`` in ground slope. An outline noise of 1 image pixel in
    camera c moves the map outline by ``|J_c^-T n|`` map pixels along ``n``
    (``J_c`` the Jacobian of image pixels per map pixel, from the remap
    coordinates, so any lens and mount), hence
    ``var(log h) ~ (|J_0^-T n|^2 + |J_k^-T n|^2) / (|n . b| / (h dq))^2``
    (``dq`` the slope per map pixel) per px^2 of outline noise. Returns its
    inverse (the weight) and ``|n . b| / |b|`` per pixel.
    """
    dq = abs(float(qe[0, 1] - qe[0, 0])) or 1e-9
    horiz = enu[k, :2] - enu[0, :2]
    hk = max(h_c - (enu[k, 2] - enu[0, 2]), 1e-6)
    n2 = np.stack([ne[sl][ri, ci], nn[sl][ri, ci]], axis=-1)
    nb = np.abs(n2 @ horiz)
    s = nb / hk / dq  # map px of outline shift along n per unit log h
    cosb = nb / (np.hypot(*horiz) + 1e-12)
    mu, mv, _ = plane_maps(cams[k], enu[k], h_c, qe[sl], qn[sl])
    var = np.zeros(ri.size)
    # map (row, col): east = +col, north = -row, so n = (east, north) is (d col, d row) = (n_e, -n_n)
    nm = np.stack([n2[:, 0], -n2[:, 1]], axis=-1)
    for u, v in ((mu0[sl], mv0[sl]), (mu, mv)):
        du_r, du_c = np.gradient(u.astype(float))
        dv_r, dv_c = np.gradient(v.astype(float))
        J = np.stack([np.stack([du_c[ri, ci], du_r[ri, ci]], -1), np.stack([dv_c[ri, ci], dv_r[ri, ci]], -1)], -2)
        ok = np.all(np.abs(J) < 1e3, axis=(-2, -1)) & (np.abs(np.linalg.det(J)) > 1e-9)
        J = np.where(ok[:, None, None], J, np.eye(2))
        m = np.linalg.solve(np.swapaxes(J, -1, -2), nm[..., None])[..., 0]  # J^-T n
        var += np.where(ok, np.sum(m * m, -1), np.inf)
    with np.errstate(divide="ignore"):
        w = s * s / var
    return np.where(np.isfinite(w), w, 0.0), cosb


def _trend_quantile(heights, cos_elev, q: float, end_q: float = 0.95) -> float:
    """Base height from outline heights that fall toward low elevations (``elevation_trend``) [m].

    Fits ``h = a + s (c - mean c)`` to the heights ``h`` against ``c = cos(elevation)`` (least
    squares, three passes dropping residuals beyond 2.5 MAD), with ``s <= 0``: the tangent point of
    a ray grazing a rounded (undercut) base edge lies ``max(0, z_c - R cos e)`` above the base, so
    it can only come down toward lower elevations (larger ``c``). Returns the line at the
    lowest-elevation end of the arc (the ``end_q`` quantile of ``c``) plus the ``q`` quantile of
    the residuals. With ``s = 0`` this is the plain ``q`` quantile.
    """
    h = np.asarray(heights, float)
    c = np.asarray(cos_elev, float)
    if h.size < 3 or np.ptp(c) <= 0:
        return float(np.quantile(h, q))
    dc = c - c.mean()
    A = np.stack([np.ones_like(dc), dc], axis=-1)
    keep = np.ones(h.size, bool)
    for _ in range(3):
        co = np.linalg.lstsq(A[keep], h[keep], rcond=None)[0]
        r = h - A @ co
        mad = np.median(np.abs(r - np.median(r)))
        nk = np.abs(r - np.median(r)) <= 2.5 * 1.4826 * mad + 1e-9
        if nk.sum() < 3:
            break
        keep = nk
    a, s = float(co[0]), min(float(co[1]), 0.0)
    res = h - (a + s * dc)
    return float(a + s * (np.quantile(c, end_q) - c.mean()) + np.quantile(res, q))


def _far_edge_sweep(lab_map, val0, other_masks, cams, enu, qe, qn, hs, names, labels, alt0, *,
                    far_cos, quantile, fine_span, n_fine, cost_box_px, max_cost, min_edge_px,
                    n_bootstrap, seed, tile_px, ref_soft=None, soft_masks=None, frontier_cos=None,
                    elevation_trend=False, views=None, min_shift_px=None):
    """Per-cloud base heights from the far outline (see :func:`cloud_base_plane_sweep`, ``target="edge"``).

    The coarse sweep (which clouds are accepted, and near which height) always compares the binary
    masks; with ``ref_soft`` (the first image's soft mask on the map) and ``soft_masks`` (the other
    images' soft masks) the fine per-pixel sweep compares grey-level outlines.

    With ``frontier_cos`` (a cosine), the estimate is the quantile of the pixels whose outline
    normal makes an angle with the baseline whose |cos| exceeds it (along-baseline pixels;
    :func:`cloud_base_plane_sweep`, module notes); when fewer than ``min_edge_px`` are left, the
    quantile of all pixels weighted by their precision (:func:`_outline_precision`). None: the
    plain quantile of all pixels.

    ``views`` (optional): each station's segmented view (the pixels its mask is defined on: inside
    ``max_zenith_deg``, outside the circumsolar disc), the first one on the map, the others in
    their images. An outline of the first view that runs along the edge of its segmented view (a
    cloud cut by the zenith limit or the sun's disc) is not a cloud edge: such pixels are left out,
    and a cost is taken only where the other view's segmented view covers the cost window, since a
    mask ends there whether or not the cloud does. Those artificial edges keep their direction
    from every station, so they match best at the top of the sweep.

    ``min_shift_px`` (optional): a coarse peak whose parallax differs by less than this from the
    sweep's lowest or highest height (the other views' shift across the map, in map pixels) is
    not resolved from that limit and is flagged ``at_sweep_limit`` like a peak on the limit.

    Returns a list of (label, k, heights, weights-free per-pixel heights, tiles, coarse cost) per cloud.
    """
    seg = lab_map > 0
    f0_bin = cv2.GaussianBlur(seg.astype(np.float32), (0, 0), 1.0)
    # reference outline of the fine sweep: the binary map, or (sub-pixel) the resampled soft mask
    f0_fine = f0_bin if ref_soft is None else cv2.GaussianBlur(np.asarray(ref_soft, np.float32), (0, 0), 1.0)
    fine_masks = other_masks if soft_masks is None else soft_masks
    ne, nn, _ = _outward_normals(seg)
    mu_ref, mv_ref = (plane_maps(cams[0], enu[0], 1.0, qe, qn)[:2] if frontier_cos is not None
                      else (None, None))
    edge = seg & ~cv2.erode(seg.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    reach = 4 + cost_box_px // 2
    k_reach = np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)
    if views is not None:
        # outline pixels whose cost window reaches beyond the first view's segmented view
        edge &= cv2.erode(np.asarray(views[0], np.uint8), k_reach, borderValue=0).astype(bool)
        views_f32 = [None] + [np.asarray(v, np.float32) for v in views[1:]]
    qnorm = np.hypot(qe, qn) + 1e-9
    far0 = (ne * qe + nn * qn) / qnorm > far_cos
    horiz = enu[:, :2] - enu[0, :2]

    def far_k(k, h):
        qk = horiz[k] / max(h - (enu[k, 2] - enu[0, 2]), 1e-6)
        de, dn = qe - qk[0], qn - qk[1]
        return (ne * de + nn * dn) / (np.hypot(de, dn) + 1e-9) > far_cos

    # the masks as float32 images for cv2.remap, converted once per station (not per height)
    src_f32 = {fine: [None] + [np.asarray(m, np.float32) for m in (fine_masks if fine else other_masks)[1:]]
               for fine in (False, True)}

    def cost_map(k, h, sl=(slice(None), slice(None)), fine=False, band=None, maps=None):
        # h: height above the first station; with ``band`` (a mask of the map window) the remap
        # coordinates are computed there only, -1e6 (outside the view) elsewhere; ``maps``: those
        # band values, already computed
        if maps is None:
            mu, mv, val = _plane_maps_in(cams[k], enu[k], h, qe[sl], qn[sl], band)
        else:
            mu, mv, val = _fill_band(maps, band)
        src = (fine_masks if fine else other_masks)[k]
        mk = cv2.remap(src_f32[fine][k], mu, mv, cv2.INTER_LINEAR, borderValue=0.0)
        if src.dtype == bool:
            mk = (mk > 0.5).astype(np.float32)  # binary mask: whole-pixel outline
        fk = cv2.GaussianBlur(np.where(val, mk, 0.0).astype(np.float32), (0, 0), 1.0)
        if views is not None:
            # only where the other view's mask is defined over the whole cost window
            vk = cv2.remap(views_f32[k], mu, mv, cv2.INTER_LINEAR, borderValue=0.0) > 0.5
            val = val & cv2.erode((vk & val).astype(np.uint8), k_reach, borderValue=0).astype(bool)
        c = cv2.boxFilter(np.abs((f0_fine if fine else f0_bin)[sl] - fk), -1, (cost_box_px, cost_box_px))
        return c, val

    n_lab = int(lab_map.max())
    sel0 = [edge & far0 & (lab_map == k) for k in range(n_lab + 1)]
    # A cost at a map pixel depends on the resampled mask within ``reach`` map px of it (OpenCV's
    # float Gaussian of sigma 1 px has a 9 px kernel, radius 4, then the cost box), so the maps are
    # computed on that band only.
    band_coarse = _band(edge & far0, reach)
    coarse = np.full((n_lab + 1, hs.size), np.nan)
    for j, h in enumerate(hs):
        tot = np.zeros((n_lab + 1,))
        cnt = np.zeros((n_lab + 1,))
        for k in range(1, len(cams)):
            c, val = cost_map(k, h, band=band_coarse)
            s = edge & far0 & far_k(k, h) & val & val0
            lab = lab_map[s]
            tot += np.bincount(lab, weights=c[s], minlength=n_lab + 1)
            cnt += np.bincount(lab, minlength=n_lab + 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            coarse[:, j] = np.where(cnt >= min_edge_px, tot / np.maximum(cnt, 1), np.nan)
    out = []
    rng = np.random.default_rng(seed)
    pad = cost_box_px + 4
    for k_lab in range(1, n_lab + 1):
        cc = coarse[k_lab]
        if not np.any(np.isfinite(cc)):
            continue
        i0 = int(np.nanargmin(cc))
        h0 = float(hs[i0])
        at_limit = i0 == 0 or i0 == hs.size - 1
        if min_shift_px is not None and not at_limit:
            # the other views' shift across the map between the peak and either limit [map px]
            dq = float(abs(qe[0, 1] - qe[0, 0]))
            b = float(np.max(np.hypot(horiz[1:, 0], horiz[1:, 1])))
            shift = b * np.abs(1.0 / h0 - 1.0 / hs[[0, -1]]) / dq
            at_limit = bool(np.min(shift) < min_shift_px)
        rr, cc_ = np.nonzero(sel0[k_lab])
        if rr.size < min_edge_px:
            continue
        r0, c0 = max(rr.min() - pad, 0), max(cc_.min() - pad, 0)
        box = (slice(r0, rr.max() + pad + 1), slice(c0, cc_.max() + pad + 1))

        def fine_pass(h_c):
            fh = np.geomspace(h_c / fine_span, h_c * fine_span, n_fine)
            hts, tls, wts, fro, cos_e = [], [], [], [], []
            for k in range(1, len(cams)):
                s = sel0[k_lab] & far_k(k, h_c)
                ri, ci = np.nonzero(s[box])
                if ri.size < min_edge_px:
                    continue
                C = np.empty((fh.size, ri.size))
                V = np.ones(ri.size, bool)
                band = _band(s[box], reach)
                bmu, bmv, bval = plane_maps_many(cams[k], enu[k], fh, qe[box][band], qn[box][band])
                for j, h in enumerate(fh):
                    c, val = cost_map(k, h, box, fine=True, band=band, maps=(bmu[j], bmv[j], bval[j]))
                    C[j] = c[ri, ci]
                    V &= val[ri, ci]
                hp, cmin = _log_parabola(fh, C)
                good = V & np.isfinite(hp) & (cmin < max_cost)
                hts.append(hp[good])
                sl_good = np.hypot(qe[box][ri[good], ci[good]], qn[box][ri[good], ci[good]])
                cos_e.append(sl_good / np.sqrt(1.0 + sl_good * sl_good))  # cos(elevation) from station 0
                tls.append(((ri[good] + r0) // tile_px) * 100000 + (ci[good] + c0) // tile_px + k * 10**10)
                if frontier_cos is not None:
                    w, cb = _outline_precision(cams, k, enu, h_c, qe, qn, box, ri[good], ci[good], ne, nn,
                                               mu_ref, mv_ref)
                    wts.append(w)
                    fro.append(cb > frontier_cos)
            return hts, tls, wts, fro, cos_e

        hts, tls, wts, fro, cos_e = fine_pass(h0)
        if soft_masks is not None and hts and sum(x.size for x in hts) >= min_edge_px:
            # the coarse (binary) peak can sit whole pixels of parallax off: centre the grey-level pass again
            h1 = float(np.median(np.concatenate(hts)))
            if abs(math.log(h1 / h0)) > math.log(1.05):
                hts, tls, wts, fro, cos_e = fine_pass(h1)
        if not hts:
            continue
        hp = np.concatenate(hts)
        tl = np.concatenate(tls)
        if hp.size < min_edge_px:
            continue
        n_frontier = 0
        use, wt = np.ones(hp.size, bool), None
        if frontier_cos is not None:
            wt = np.concatenate(wts)
            use = np.concatenate(fro) & (wt > 0)
            n_frontier = int(use.sum())
            if n_frontier >= min_edge_px:
                wt = None  # along-baseline pixels: their precisions differ little, a plain quantile
            else:
                use = wt > 0  # too few: every pixel, weighted by its precision
            if not use.any():
                use, wt = np.ones(hp.size, bool), None

        ce = np.concatenate(cos_e)
        trend = bool(elevation_trend and quantile is not None and frontier_cos is not None and wt is None
                     and n_frontier >= min_edge_px)

        def stat(x, w, c=None):
            if quantile is None:
                return lower_mode(x)
            if trend:
                return _trend_quantile(x, c, quantile)
            return float(np.quantile(x, quantile)) if w is None else _weighted_quantile(x, w, quantile)

        hu, wu, cu = hp[use], (wt[use] if wt is not None else None), ce[use]
        est = stat(hu, wu, cu)
        tiles, tid = np.unique(tl[use], return_inverse=True)
        boots = []
        if tiles.size >= 3:
            groups = [np.flatnonzero(tid == t) for t in range(tiles.size)]
            for _ in range(n_bootstrap):
                pick = rng.integers(0, tiles.size, tiles.size)
                ix = np.concatenate([groups[p] for p in pick])
                boots.append(stat(hu[ix], wu[ix] if wu is not None else None, cu[ix]))
        sigma = float(np.std(boots, ddof=1)) if len(boots) >= 2 else math.nan
        med = float(np.median(hp))
        spread = float(np.median(np.abs(hp - med)) * 1.4826)
        sigma_sampling = sigma
        if frontier_cos is not None:
            # shape term: the far outline's height varies around the cloud (rounded edges, bulging
            # sides) by its spread, and where on it the base edge lies is unknown
            sigma = float(math.hypot(sigma if np.isfinite(sigma) else 0.0, spread))
        out.append(CloudBaseEstimate(
            cloud=f"{names[0]}:{k_lab}", pixel=tuple(representative_pixel(labels, k_lab)),
            altitude_m=est + alt0, height_m=est, sigma_m=sigma, spread_m=spread,
            ci95=(est + alt0 - 1.96 * sigma, est + alt0 + 1.96 * sigma), n_points=int(hp.size),
            diagnostics={"target": "edge", "coarse_peak_m": h0, "at_sweep_limit": bool(at_limit),
                         "median_height_m": med, "median_altitude_m": med + alt0, "quantile": quantile,
                         "n_tiles": int(tiles.size), "n_frontier": n_frontier, "frontier_cos": frontier_cos,
                         "sigma_sampling_m": sigma_sampling, "elevation_trend": trend,
                         "min_coarse_cost": float(np.nanmin(cc))},
        ))
    return out, coarse


def _sweep_heights(heights_m, min_height_m, max_height_m, n_coarse) -> np.ndarray:
    """Candidate heights above the reference station [m]: ``heights_m`` sorted, or a geometric grid."""
    if heights_m is None:
        return np.geomspace(min_height_m, max_height_m, n_coarse)
    hs = np.sort(np.asarray(heights_m, float))
    if hs.size < 3 or np.any(hs <= 0):
        raise InputError(f"heights_m: expected at least 3 positive heights [m], got {hs}")
    return hs


def _edge_result(imgs, cams, enu, positions, names, labels, lab_map, val0, qe, qn, alt0, *, segmentation,
                 max_zenith_deg, utc, sun_exclusion_deg, heights_m, min_height_m, max_height_m, n_coarse,
                 far_cos, quantile, min_overlap_px, n_bootstrap, seed, subpixel=False, frontier_cos=None,
                 elevation_trend=False):
    """``target="edge"``: the CloudBaseResult, or None when no cloud has enough far outline."""
    masks = [None] + [_cloud_mask(imgs[k], cams[k], segmentation, max_zenith_deg, utc, positions[k], sun_exclusion_deg)
                      for k in range(1, len(imgs))]
    hs = _sweep_heights(heights_m, min_height_m, max_height_m, n_coarse)
    ref_soft = soft = None
    if subpixel:
        soft = [None] + [soft_cloud_mask(imgs[k], masks[k]) for k in range(1, len(imgs))]
        mu0, mv0, _ = plane_maps(cams[0], enu[0], 1.0, qe, qn)
        soft0 = soft_cloud_mask(imgs[0], labels > 0)
        ref_soft = np.where(val0, cv2.remap(soft0, mu0, mv0, cv2.INTER_LINEAR, borderValue=0.0), 0.0)
    # where each mask is defined (the zenith limit, the circumsolar disc): the first view's on the map
    views = [segmented_view(cams[k], max_zenith_deg, utc, positions[k], sun_exclusion_deg) for k in range(len(imgs))]
    mu0, mv0, _ = plane_maps(cams[0], enu[0], 1.0, qe, qn)
    views[0] = val0 & (cv2.remap(views[0].astype(np.float32), mu0, mv0, cv2.INTER_LINEAR, borderValue=0.0) > 0.5)
    edge = _edge_clouds(lab_map, val0, masks, cams, enu, qe, qn, hs, names, labels, alt0, far_cos=far_cos,
                        quantile=quantile, n_bootstrap=n_bootstrap, seed=seed, ref_soft=ref_soft,
                        soft_masks=soft, frontier_cos=frontier_cos, elevation_trend=elevation_trend,
                        views=views, min_shift_px=MIN_SHIFT_PX)
    if edge is None:
        return None
    est, coarse, clouds, pooled, scene, rejected = edge
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        scene_curve = np.nanmean(coarse[1:], axis=0)
    return _edge_base_result(
        "plane_sweep", est, clouds, scene,
        {"stations": "+".join(names), "heights_m": hs, "score": -scene_curve,
         "map_px": int(qe.shape[0]), "stations_enu_m": enu.tolist(), "target": "edge",
         "pooled_height_m": pooled.height_m, "rejected_clouds": rejected},
    )


def _edge_clouds(lab_map, val0, masks, cams, enu, qe, qn, hs, names, labels, alt0, *, far_cos, quantile,
                 n_bootstrap, seed, ref_soft=None, soft_masks=None, frontier_cos=None, elevation_trend=False,
                 views=None, min_shift_px=None):
    """:func:`_far_edge_sweep` with the fixed settings of ``target="edge"``, and the clouds it accepts.

    Returns
    -------
    tuple or None
        ``(est, coarse, clouds, pooled, scene, rejected)``: every cloud's
        estimate and the coarse cost curves, the accepted clouds (finite and
        not at a sweep limit), the largest of them, the scene estimate
        (:func:`_combine_clouds`) and the labels of the rejected clouds;
        None when no cloud is accepted.
    """
    est, coarse = _far_edge_sweep(lab_map, val0, masks, cams, enu, qe, qn, hs, names, labels, alt0,
                                  far_cos=far_cos, quantile=quantile, fine_span=1.4, n_fine=41, cost_box_px=5,
                                  max_cost=0.3, min_edge_px=8, n_bootstrap=n_bootstrap, seed=seed, tile_px=8,
                                  ref_soft=ref_soft, soft_masks=soft_masks, frontier_cos=frontier_cos,
                                  elevation_trend=elevation_trend, views=views, min_shift_px=min_shift_px)
    clouds = [e for e in est if np.isfinite(e.height_m) and not e.diagnostics["at_sweep_limit"]]
    if not clouds:
        return None
    rejected = [e.cloud for e in est if e not in clouds]
    pooled = max(clouds, key=lambda e: e.n_points)
    return est, coarse, clouds, pooled, _combine_clouds(clouds, pooled, alt0), rejected


def _edge_base_result(method, est, clouds, scene, diagnostics) -> CloudBaseResult:
    """The CloudBaseResult of a far-outline sweep (no triangulated points; inliers are the accepted clouds' pixels)."""
    return CloudBaseResult(
        method=method,
        scene=scene,
        clouds=tuple(clouds),
        points_enu_m=np.zeros((0, 3)),
        residuals=np.zeros(0),
        n_matches=int(sum(e.n_points for e in est)),
        n_inliers=int(sum(e.n_points for e in clouds)),
        diagnostics=diagnostics,
    )
