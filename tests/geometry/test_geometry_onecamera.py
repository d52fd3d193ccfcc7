"""One-camera far-outline sweep (two frames and the wind), and the outline-height trend with elevation.

Analytic scenes only (no Mitsuba): box clouds (:func:`geometry_skysim.render_boxes`) and cumulus-like
unions of spheres cut by a flat base plane (:func:`render_cut_spheres`, below), whose base edge is
undercut: for a sphere of radius R centred z_c above the base, a ray at elevation e grazes the far
side at ``z_c - R cos e`` above the base, or at the base corner when that is below 0.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import geometry_skysim as sky
from allsky_core.geometry import cloud_base_one_camera, cloud_base_plane_sweep
from allsky_core.geometry.cloudbase_one import wind_displacement_m
from allsky_core.geometry.planesweep import _trend_quantile

SITE = (53.33, -9.90, 20.0)


def _shifted(boxes, w):
    return [([lo[0] + w[0], lo[1] + w[1], lo[2]], [hi[0] + w[0], hi[1] + w[1], hi[2]]) for lo, hi in boxes]


def _two_boxes(h):
    w = 0.35 * h
    return [([0.6 * h, 0.3 * h, h], [0.6 * h + w, 0.3 * h + w, 1.4 * h]),
            ([-0.9 * h - w, -0.5 * h - w, h], [-0.9 * h, -0.5 * h, 1.4 * h])]


def render_cut_spheres(cam, station_enu, spheres, base_m, ss=2):
    """uint8 RGB image of unions of spheres cut below by the plane ``z = base_m`` (ENU, m).

    ``spheres``: list of (centre (3,), radius). The flat base is grey (150), the rounded sides white
    (235) with a brightness texture; ``ss`` x ``ss`` supersampling.
    """
    o = np.asarray(station_enu, float)

    def shade(d, valid):
        col = np.where(valid[..., None], sky.SKY, 0.0)
        best = np.full(valid.shape, np.inf)
        with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            t_plane = (base_m - o[2]) / d[..., 2]
            for c, r in spheres:
                oc = o - np.asarray(c, float)
                b = d @ oc
                disc = b * b - (oc @ oc - r * r)
                t_in, t_out = -b - np.sqrt(disc), -b + np.sqrt(disc)
                t_enter = np.maximum(t_in, t_plane)  # below the base plane: enter through the base
                hit = valid & (disc > 0) & (d[..., 2] > 0) & (t_enter < t_out) & (t_enter > 0) & (t_enter < best)
                if not np.any(hit):
                    continue
                p = o + t_enter[..., None] * d
                on_base = t_plane >= t_in
                tex = 12 * np.sin(p[..., 0] / 37.0) * np.sin(p[..., 1] / 29.0 + p[..., 2] / 41.0)
                shade_ = np.where(on_base, 150.0, 235.0) + tex
                col = np.where(hit[..., None], shade_[..., None] * np.ones(3), col)
                best = np.where(hit, t_enter, best)
        return col

    return sky.supersample(cam, ss, shade)


# -- one camera: far-outline sweep with the wind displacement as the baseline --------------------

def _one_camera_boxes(h, wdir, alt=SITE[2], **kw):
    cam = sky.camera("equidistant", 128)
    v, dt = 8.0, 60.0
    w = wind_displacement_m(v, wdir, dt)
    a = sky.render_boxes(cam, [0, 0, 0], _two_boxes(h))
    b = sky.render_boxes(cam, [0, 0, 0], _shifted(_two_boxes(h), w))
    return cloud_base_one_camera(a, b, cam, dt, v, wdir, station_altitude_m=alt, **kw)


def test_one_camera_edge_height_does_not_depend_on_the_station_altitude():
    # The far-outline sweep once put the second frame's plane at h + station altitude: heights came out low by
    # the station altitude (the one-camera edge approach shares that sweep).
    h = 1500.0
    heights = []
    for alt in (0.0, 400.0):
        r = _one_camera_boxes(h, 250.0, alt=alt)
        assert r.diagnostics["approach"] == "edge"
        assert all(c.altitude_m == pytest.approx(c.height_m + alt) for c in r.clouds)
        heights.append(sorted(c.height_m for c in r.clouds))
    assert len(heights[0]) == 2
    assert np.allclose(heights[0], heights[1], atol=1.0)
    assert all(abs(x - h) / h < 0.03 for x in heights[0])


@pytest.mark.parametrize("wdir", [250.0, 180.0])
def test_one_camera_edge_uses_near_frontier_pixels_along_the_wind(wdir):
    # Default: along-baseline outline pixels (outline normal within 37 deg of the wind displacement, the virtual
    # baseline) and quantile 0.05; on boxes every far outline is the base edge, so the base within 3 % and
    # each cloud's 95 % interval (bootstrap + outline-height spread) holds it, for either wind direction.
    h = 1500.0
    r = _one_camera_boxes(h, wdir)
    assert len(r.clouds) == 2
    for c in r.clouds:
        assert c.diagnostics["frontier_cos"] == 0.8 and c.diagnostics["quantile"] == 0.05
        assert c.diagnostics["n_frontier"] > 0  # (fewer than 8: every pixel, weighted by its precision)
        assert abs(c.height_m - h) / h < 0.03
        assert abs(c.height_m - h) <= 1.96 * c.sigma_m
        assert not c.sigma_m < c.diagnostics["sigma_sampling_m"]
    old = _one_camera_boxes(h, wdir, frontier_cos=None, edge_quantile=0.25)
    assert all(c.diagnostics["n_frontier"] == 0 for c in old.clouds)


def test_one_camera_tracking_does_not_use_the_sweep():
    # approach="tracking" is feature tracks and eq. 2.1-2.2: no far-outline options reach it.
    cam = sky.camera("equidistant", 256)
    field = sky.plane_field(seed=2)
    h, v, wdir, dt = 1500.0, 10.0, 250.0, 30.0
    w = wind_displacement_m(v, wdir, dt)
    a = sky.render_plane(cam, [0, 0, 0], h, field)
    b = sky.render_plane(cam, [0, 0, 0], h, field, shift_m=w)
    r1 = cloud_base_one_camera(a, b, cam, dt, v, wdir, approach="tracking")
    r2 = cloud_base_one_camera(a, b, cam, dt, v, wdir, approach="tracking", frontier_cos=None, edge_quantile=0.5,
                               elevation_trend=True)
    assert "approach" not in r1.diagnostics
    assert r1.altitude_m == r2.altitude_m and r1.n_inliers == r2.n_inliers


# -- the outline-height trend with elevation -------------------------------------------------------

def test_trend_quantile_takes_the_lowest_elevation_end_of_a_rising_edge():
    # Tangent height max(0, z_c - R cos e) on a 300 m sphere centred 250 m above a 1500 m base, over the
    # elevations of a far-outline arc (cos e 0.45-0.60), plus 1 % noise: the plain 5 % quantile mixes the whole
    # rounded edge; the line gives the edge's height at the arc's lowest-elevation end (95 % of cos e), which
    # is lower but, the corner lying outside the arc, still above the base (the method's limit).
    rng = np.random.default_rng(0)
    c = rng.uniform(0.45, 0.60, 300)
    base = 1500.0
    noise = rng.normal(0, 15.0, c.size)
    h = base + np.maximum(0.0, 250.0 - 300.0 * c) + noise
    plain = np.quantile(h, 0.05)
    est = _trend_quantile(h, c, 0.05)
    end = base + 250.0 - 300.0 * np.quantile(c, 0.95) + np.quantile(noise, 0.05)
    assert abs(est - end) < 5.0
    assert plain - est > 8.0 and est > base


def test_trend_quantile_is_the_plain_quantile_without_a_falling_trend():
    rng = np.random.default_rng(1)
    c = rng.uniform(0.4, 0.7, 200)
    flat = 2000.0 + rng.normal(0, 20.0, c.size)
    assert _trend_quantile(flat, c, 0.05) == pytest.approx(np.quantile(flat, 0.05), abs=8.0)
    # heights that rise toward low elevation cannot come from an undercut edge: the slope is clamped to 0
    rising = flat + 400.0 * (c - 0.4)
    assert _trend_quantile(rising, c, 0.05) == pytest.approx(np.quantile(rising, 0.05), abs=1e-6)
    assert _trend_quantile(flat[:2], c[:2], 0.5) == pytest.approx(np.median(flat[:2]))


def test_trend_quantile_on_a_plane_sweep_of_cut_spheres():
    # Two cameras 500 m apart, two cumulus-like clouds at 1500 m (three spheres each, R 240-300 m, centres
    # 180-220 m above the flat base that cuts them: a strongly undercut base edge), seen steeply: the
    # along-baseline outline lies on the rounded edge (measured at 128 px: +4.1 and +2.5 %); the elevation
    # trend takes the arc's lowest-elevation end and comes closer to the base (+3.2 and +1.2 %), still above.
    cam = sky.camera("equidistant", 128)
    h = 1500.0

    def clouds(e, n):
        return [((e, n, h + 220.0), 300.0), ((e + 250.0, n + 80.0, h + 200.0), 260.0),
                ((e - 200.0, n - 60.0, h + 180.0), 240.0)]

    sph = clouds(600.0, 350.0) + clouds(-700.0, -450.0)
    a = render_cut_spheres(cam, [0, 0, 0], sph, h)
    b = render_cut_spheres(cam, [500, 0, 0], sph, h)
    import pymap3d

    pos = [SITE, pymap3d.enu2geodetic(500, 0, 0, *SITE)]
    plain = cloud_base_plane_sweep([a, b], [cam, cam], pos)
    trend = cloud_base_plane_sweep([a, b], [cam, cam], pos, elevation_trend=True)
    assert len(plain.clouds) == len(trend.clouds) == 2
    ep = {c.cloud: (c.height_m - h) / h for c in plain.clouds}
    et = {c.cloud: (c.height_m - h) / h for c in trend.clouds}
    assert all(c.diagnostics["elevation_trend"] for c in trend.clouds)
    assert not any(c.diagnostics["elevation_trend"] for c in plain.clouds)
    assert min(ep.values()) > 0.01  # the rounded edge: the plain along-baseline quantile is high on both clouds
    assert all(0.0 < et[k] < ep[k] for k in ep)
    assert np.mean(list(et.values())) < np.mean(list(ep.values())) - 0.005
