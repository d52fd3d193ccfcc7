"""Geometry estimators on analytic skies (geometry_skysim: textured cloud planes and box clouds
drawn through the lens model, no Mitsuba). Expected values are the geometry the images were drawn with."""

import json
import math

import numpy as np
import pymap3d
import pytest

import geometry_skysim as sky
from allsky_core.errors import (
    BelowHorizonError,
    DegenerateGeometryError,
    ImageShapeError,
    InputError,
    NoDetectionError,
    NoOverlapError,
)
from allsky_core.geometry import (
    cloud_base_network,
    cloud_base_one_camera,
    cloud_base_plane_sweep,
    cloud_base_stereo_sparse,
    cloud_top_direct,
    cloud_top_xor,
    frame_station,
    georeference,
    locate_clouds,
    pixels_to_plane,
    stations_enu,
    thesis_cldbase1,
    thesis_cldbase2,
    thesis_inclination_map,
    wind_displacement_m,
)

SITE = (53.33, -9.90, 20.0)
PROJ = ["equidistant", "equisolid", "orthographic", "stereographic"]


def pos(e, n, u=0.0):
    return pymap3d.enu2geodetic(e, n, u, *SITE)


@pytest.fixture(scope="module")
def field():
    return sky.plane_field(seed=2)


# -- one camera ---------------------------------------------------------------------------------

@pytest.mark.parametrize("proj", PROJ)
def test_one_camera_exact_wind(proj, field):
    cam = sky.camera(proj, 256)
    h, v, wdir, dt = 1500.0, 10.0, 250.0, 30.0
    w = wind_displacement_m(v, wdir, dt)
    a = sky.render_plane(cam, [0, 0, 0], h, field)
    b = sky.render_plane(cam, [0, 0, 0], h, field, shift_m=w)
    # A textured layer: feature tracking; the far-outline default is for isolated clouds.
    r = cloud_base_one_camera(a, b, cam, dt, v, wdir, station_altitude_m=SITE[2], approach="tracking")
    assert abs(r.altitude_m - SITE[2] - h) / h < 0.05
    assert r.n_inliers >= 20 and np.isfinite(r.sigma_m) and r.clouds
    assert abs(r.scene.height_m - h) < 4 * r.sigma_m + 0.01 * h


def test_wind_displacement_direction():
    # wind from the west (270 deg) carries clouds east
    np.testing.assert_allclose(wind_displacement_m(10.0, 270.0, 60.0), [600.0, 0.0], atol=1e-9)


def test_one_camera_bad_input(field):
    cam = sky.camera("equidistant", 128)
    a = sky.render_plane(cam, [0, 0, 0], 1500, field)
    with pytest.raises(InputError, match="dt_s"):
        cloud_base_one_camera(a, a, cam, 0.0, 10.0, 250.0)
    with pytest.raises(InputError, match="wind_speed_mps"):
        cloud_base_one_camera(a, a, cam, 30.0, 0.0, 250.0)
    with pytest.raises(ImageShapeError, match="image_2"):
        cloud_base_one_camera(a, a[:100], cam, 30.0, 10.0, 250.0)
    blank = np.zeros_like(a) + sky.SKY.astype(np.uint8)
    with pytest.raises(NoDetectionError):
        cloud_base_one_camera(blank, blank, cam, 30.0, 10.0, 250.0, cloud_mask=np.zeros(a.shape[:2], bool))


def test_thesis_cldbase1_matches_law_of_sines():
    inc = thesis_inclination_map(201, 201)
    row = 100  # Matlab row 101 = centre row
    # case 2: the cloud crosses the N-S line; symmetric points -> h = vt / (2 tan i)
    c1, c2 = 100 - 60, 100 + 60
    i = inc[row, c1]
    assert inc[row, c2] == pytest.approx(i)
    h = thesis_cldbase1((c1, row), (c2, row), 10.0, 100.0, inc)
    assert h == pytest.approx(1000.0 / (2 * math.tan(math.radians(i))), rel=1e-12)
    # case 1: both on the east (left), moving towards the centre: h = vt / (tan i1 - tan i2)
    c1, c2 = 100 - 80, 100 - 40
    i1, i2 = inc[row, c1], inc[row, c2]
    h = thesis_cldbase1((c1, row), (c2, row), 10.0, 100.0, inc)
    t = math.tan
    assert h == pytest.approx(1000.0 / (t(math.radians(i1)) - t(math.radians(i2))), rel=1e-12)
    with pytest.raises(InputError, match="dt_s"):
        thesis_cldbase1((c1, row), (c2, row), 10.0, 0.0, inc)


def test_thesis_cldbase2_formula():
    inc = np.full((100, 100), 30.0)
    # rp1 from centre (50, 50) in Matlab coordinates: pixel (u, v) = (69, 49) -> (70, 50): rp = 20
    cb1, cb2 = thesis_cldbase2((69, 49), (59, 49), 500.0, inc)
    assert cb1 == pytest.approx(1.25 * 20 / math.tan(math.radians(30)) * 500 / 10)
    assert cb2 == pytest.approx(1.25 * 10 / math.tan(math.radians(30)) * 500 / 10)
    with pytest.raises(DegenerateGeometryError, match="baseline_m"):
        thesis_cldbase2((69, 49), (59, 49), 0.0, inc)
    with pytest.raises(DegenerateGeometryError, match="disparity"):
        thesis_cldbase2((69, 49), (69, 49), 500.0, inc)


# -- two cameras --------------------------------------------------------------------------------

@pytest.mark.parametrize("proj", PROJ)
@pytest.mark.parametrize("h", [1500.0, 3000.0])
def test_stereo_sparse_plane(proj, h, field):
    cam = sky.camera(proj, 256)
    a = sky.render_plane(cam, [0, 0, 0], h, field)
    b = sky.render_plane(cam, [500, 0, 0], h, field)
    r = cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(500, 0), base_statistic="median")
    assert abs(r.altitude_m - SITE[2] - h) / h < 0.02
    assert r.n_inliers >= 20
    assert np.median(r.residuals) < 0.005 * h  # miss distances
    assert r.diagnostics["baseline_length_m"] == pytest.approx(500.0, abs=0.01)
    json.dumps(r.records("A+B"))


def test_stereo_sparse_bad_input(field):
    cam = sky.camera("equidistant", 128)
    a = sky.render_plane(cam, [0, 0, 0], 1500, field)
    with pytest.raises(DegenerateGeometryError, match="baseline"):
        cloud_base_stereo_sparse(a, a, cam, cam, SITE, SITE)
    with pytest.raises(ImageShapeError, match="image_b"):
        cloud_base_stereo_sparse(a, a[:, :120], cam, cam, SITE, pos(500, 0))
    blank = np.zeros_like(a) + sky.SKY.astype(np.uint8)
    with pytest.raises(NoDetectionError):
        cloud_base_stereo_sparse(blank, blank, cam, cam, SITE, pos(500, 0),
                                 mask_a=np.zeros(a.shape[:2], bool), mask_b=np.zeros(a.shape[:2], bool))


@pytest.mark.parametrize("proj", ["equidistant", "orthographic"])
@pytest.mark.parametrize("h", [500.0, 3000.0])
def test_plane_sweep_plane(proj, h, field):
    # A textured layer: the ZNCC sweep (target="base"); the far-outline default is for isolated clouds.
    cam = sky.camera(proj, 256)
    a = sky.render_plane(cam, [0, 0, 0], h, field)
    b = sky.render_plane(cam, [500, 0, 0], h, field)
    r = cloud_base_plane_sweep([a, b], [cam, cam], [SITE, pos(500, 0)], target="base")
    assert abs(r.altitude_m - SITE[2] - h) / h < 0.02
    assert len(r.clouds) >= 1 and np.isfinite(r.sigma_m)
    errs = [abs(c.height_m - h) / h for c in r.clouds]
    assert np.median(errs) < 0.02


def test_plane_sweep_no_overlap(field):
    cam = sky.camera("equidistant", 128)
    narrow = sky.camera("equidistant", 128, fov_deg=120.0)
    a = sky.render_plane(cam, [0, 0, 0], 1500, field)
    b = sky.render_plane(narrow, [60000, 0, 0], 1500, field)
    with pytest.raises(NoOverlapError, match="do not overlap"):
        cloud_base_plane_sweep([a, b], [cam, narrow], [SITE, pos(60000, 0)])
    with pytest.raises(InputError, match="at least 2"):
        cloud_base_plane_sweep([a], [cam], [SITE])


def test_network_three_stations(field):
    cam = sky.camera("equisolid", 256)
    st = [[0, 0, 0], [500, 0, 0], [0, 500, 0]]
    h = 1500.0
    imgs = [sky.render_plane(cam, p, h, field) for p in st]
    r = cloud_base_network(imgs, [cam] * 3, [pos(*p) for p in st], base_statistic="median")
    assert abs(r.altitude_m - SITE[2] - h) / h < 0.02
    assert r.diagnostics["points_by_rays"].get(3, 0) > 10  # features seen by all three
    with pytest.raises(InputError, match="at least 3"):
        cloud_base_network(imgs[:2], [cam] * 2, [pos(*p) for p in st[:2]])


# -- geo-referencing ------------------------------------------------------------------------------

BOXES = [([800, -300, 1480], [1400, 300, 1481]), ([-2000, 1500, 1480], [-1500, 2300, 1481])]


@pytest.mark.parametrize("proj", PROJ)
def test_locate_clouds_within_2_percent_of_range(proj):
    cam = sky.camera(proj, 256)
    img = sky.render_boxes(cam, [0, 0, 0], BOXES, ss=2)
    # Flat plates (no sides): the whole footprint is the cloud; the far-edge default is for 3-D clouds.
    locs = locate_clouds(img, cam, 1500.0, SITE, centroid="footprint")
    truth = {0: np.array([1100.0, 0.0]), 1: np.array([-1750.0, 1900.0])}
    assert len(locs) == 2
    for L in locs:
        k = min(truth, key=lambda k: np.linalg.norm(truth[k] - L.centroid_enu_m[:2]))
        err = np.linalg.norm(truth[k] - L.centroid_enu_m[:2])
        assert err < 0.02 * np.linalg.norm(truth[k])
        assert L.zenith_deg < 70
    big = min(locs, key=lambda L: abs(L.centroid_enu_m[0] - 1100))
    assert big.area_m2 == pytest.approx(600 * 600, rel=0.08)
    # widths are limited by the image resolution: allow 3 pixel footprints at the cloud's range
    # (the box's corners are rounded by the mask cleaning)
    from allsky_core.geometry.cloudbase_two import _angle_per_px

    d = np.array([1100.0, 0.0, 1480.0])
    px_m = np.linalg.norm(d) * float(_angle_per_px(cam, d / np.linalg.norm(d))) / (d[2] / np.linalg.norm(d))
    assert abs(big.width_feret_m - 600 * math.sqrt(2)) < 3 * px_m
    assert abs(big.width_eq24_m - 600) < 3 * px_m
    assert big.bearing_deg == pytest.approx(90.0, abs=1.0)
    json.dumps(big.records("A"))


def test_georeference_transforms():
    cam = sky.camera("equidistant", 128)
    img = sky.render_boxes(cam, [0, 0, 0], BOXES, ss=1)
    gm = georeference(img, cam, 1500.0, SITE, m_per_px=20.0, extent_m=2000.0)
    assert gm.shape == (200, 200) and gm.valid.all()
    e, n = 1234.0, -567.0
    c, r = gm.pixel(e, n)
    np.testing.assert_allclose(gm.enu(c, r)[:2], [e, n], atol=1e-9)
    lat, lon = gm.latlon(c, r)
    lat2, lon2, _ = pymap3d.enu2geodetic(e, n, 1480.0, *SITE)
    assert lat == pytest.approx(lat2, abs=1e-9) and lon == pytest.approx(lon2, abs=1e-9)
    dist, bearing, _ = gm.distance_bearing(c, r)
    assert dist == pytest.approx(math.hypot(e, n)) and bearing == pytest.approx(math.degrees(math.atan2(e, n)) % 360)
    # the box at 800..1400 east lands there on the map
    c0, r0 = gm.pixel(1100.0, 0.0)
    assert gm.image[int(r0), int(c0), 0] > 120  # base grey ~150, sky red 60
    c1, r1 = gm.pixel(0.0, 0.0)
    assert gm.image[int(r1), int(c1), 0] < 80


def test_georeference_bad_input():
    cam = sky.camera("equidistant", 128)
    img = np.zeros((128, 128, 3), np.uint8)
    with pytest.raises(BelowHorizonError, match="not above the camera"):
        georeference(img, cam, 10.0, SITE)
    with pytest.raises(ImageShapeError, match="image"):
        georeference(img[:64], cam, 1500.0, SITE)
    with pytest.raises(BelowHorizonError, match="do not see the plane"):
        pixels_to_plane([[0.0, 0.0]], cam, 1500.0, SITE)  # corner: outside the image circle


# -- cloud top ------------------------------------------------------------------------------------

@pytest.mark.parametrize("proj", ["equidistant", "stereographic"])
def test_cloud_top_xor_box(proj):
    cam = sky.camera(proj, 256)
    box = ([1200, -300, 1500], [1800, 300, 2200])
    ia = sky.render_boxes(cam, [0, 0, 0], [box])
    ib = sky.render_boxes(cam, [500, 0, 0], [box])
    mid = np.array([1500.0, 0.0, 1500.0])
    pix, _ = cam.project(mid / np.linalg.norm(mid))
    site0 = (SITE[0], SITE[1], 0.0)
    r = cloud_top_xor(ia, ib, cam, cam, site0, pymap3d.enu2geodetic(500, 0, 0, *site0), 1500.0, pix)
    assert abs(r.top_altitude_m - 2200) / 2200 < 0.15
    assert r.interval_m[0] <= 2200 <= r.interval_m[1]
    assert r.diagnostics["side_px"] > 0
    d = cloud_top_direct(ia, cam, site0, pix, 1200.0)  # distance of the near wall
    assert abs(d.top_altitude_m - 2200) / 2200 < 0.05
    assert d.interval_m[0] <= 2200 <= d.interval_m[1]


def test_cloud_top_no_side():
    cam = sky.camera("equidistant", 128)
    flat = ([-300, -300, 1500], [800, 300, 1501])  # a thin sheet over both cameras: no side
    ia = sky.render_boxes(cam, [0, 0, 0], [flat], ss=1)
    ib = sky.render_boxes(cam, [500, 0, 0], [flat], ss=1)
    pix, _ = cam.project(np.array([250.0, 0.0, 1500.0]) / np.linalg.norm([250.0, 0.0, 1500.0]))
    site0 = (SITE[0], SITE[1], 0.0)
    with pytest.raises(NoDetectionError, match="no cloud side"):
        cloud_top_xor(ia, ib, cam, cam, site0, pymap3d.enu2geodetic(500, 0, 0, *site0), 1500.0, pix)


def test_lower_mode_targets_the_base():
    from allsky_core.geometry.results import lower_mode

    rng = np.random.default_rng(0)
    base = 1000 + rng.normal(0, 5, 150)
    sides = rng.uniform(1000, 1600, 200)  # features on sides and tops
    v = np.concatenate([base, sides])
    assert np.median(v) > 1050  # the median is pulled up by the sides
    # the lowest mode stays near the base (the sides' density on its upper flank biases it a little)
    assert abs(lower_mode(v) - 1000) < 0.2 * (np.median(v) - 1000)
    assert abs(lower_mode(base) - 1000) < 3  # flat base: unbiased


def test_sun_exclusion_disc():
    from allsky_core.geometry._common import sun_exclusion

    cam = sky.camera("equidistant", 128)
    m = sun_exclusion(cam, "2026-06-21T12:00:00Z", SITE, 20.0)
    assert 0 < m.mean() < 0.2
    # the excluded disc lies towards the south at midday in June at 53 N (image bottom)
    rows = np.nonzero(m)[0]
    assert rows.mean() > 64


def test_stereo_ransac_recovers_heading_error(field):
    # camera B is mounted 1 deg off in heading; the estimator is given heading 0
    cam = sky.camera("equidistant", 256)
    cam_b_true = sky.camera("equidistant", 256, heading_deg=1.0)
    h = 3000.0
    a = sky.render_plane(cam, [0, 0, 0], h, field)
    b = sky.render_plane(cam_b_true, [500, 0, 0], h, field)
    plain = cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(500, 0), epipolar_threshold_px=3.0,
                                     matcher="sift_raw", base_statistic="lower_mode")
    refined = cloud_base_stereo_sparse(a, b, cam, cam, SITE, pos(500, 0), refine_rotation=True,
                                       matcher="sift_raw", base_statistic="lower_mode")
    assert abs(plain.altitude_m - SITE[2] - h) / h > 0.03  # the heading error biases the base
    assert abs(refined.altitude_m - SITE[2] - h) / h < 0.01
    assert abs(abs(refined.diagnostics["rotation_b_deg"][2]) - 1.0) < 0.1


def test_cloud_top_clear_sky_is_a_named_error():
    cam = sky.camera("equidistant", 128)
    ia = sky.render_boxes(cam, [0, 0, 0], [], ss=1)
    ib = sky.render_boxes(cam, [500, 0, 0], [], ss=1)
    pix, _ = cam.project(np.array([250.0, 0.0, 1500.0]) / np.linalg.norm([250.0, 0.0, 1500.0]))
    site0 = (SITE[0], SITE[1], 0.0)
    with pytest.raises(NoDetectionError, match="no cloud region"):
        cloud_top_xor(ia, ib, cam, cam, site0, pymap3d.enu2geodetic(500, 0, 0, *site0), 1500.0, pix)


# -- sub-pixel outline and shape uncertainty ------------------------------------------------------

def test_soft_cloud_mask_moves_with_the_outline_below_a_pixel():
    from allsky_core.geometry._common import soft_cloud_mask

    # A straight cloud edge at x0 + t (t = 0 ... 0.9 px), anti-aliased: cloud grey left of it, blue sky right.
    n = 32
    xx = np.arange(n, dtype=float)[None, :].repeat(n, 0)
    soft_pos, bin_pos = [], []
    for t in np.arange(10) / 10:
        cover = np.clip(15.0 + t - xx + 0.5, 0.0, 1.0)  # pixel [x-0.5, x+0.5] covered left of 15 + t
        img = np.clip(np.round((1 - cover)[..., None] * sky.SKY + cover[..., None] * 200.0), 0, 255).astype(np.uint8)
        f = img.astype(float)
        nbrr = (f[..., 2] - f[..., 0]) / (f[..., 2] + f[..., 0])
        binary = nbrr < 0.5 * (np.nanmin(nbrr) + np.nanmax(nbrr))
        soft = soft_cloud_mask(img, binary)
        assert soft.dtype == np.float32 and soft.min() >= 0 and soft.max() <= 1
        soft_pos.append(soft[8:24].sum(1).mean() - t)  # edge position minus the true shift
        bin_pos.append(binary[8:24].sum(1).mean() - t)
    # the binary edge moves in whole pixels (a staircase: residual spread ~0.29 px); the soft one follows t
    assert np.std(bin_pos) > 0.2
    assert np.std(soft_pos) < 0.1
    assert np.ptp(soft_pos) < 0.35
    assert np.array_equal(soft_cloud_mask(img[..., :2], binary), binary.astype(np.float32))  # no colour: binary


def test_plane_sweep_subpixel_outline_on_boxes():
    # Box clouds at 128 px: the far outline is the far base edge exactly. With whole-pixel (binary) outlines
    # the sweep was 6-14 % low here; the grey-level outline (default) brings it to 1-4 %.
    cam = sky.camera("equidistant", 128)
    errs = {}
    for h in (1500.0, 2800.0):
        w = 0.35 * h
        boxes = [([0.6 * h, 0.3 * h, h], [0.6 * h + w, 0.3 * h + w, 1.4 * h]),
                 ([-0.9 * h - w, -0.5 * h - w, h], [-0.9 * h, -0.5 * h, 1.4 * h])]
        a = sky.render_boxes(cam, [0, 0, 0], boxes)
        b = sky.render_boxes(cam, [500, 0, 0], boxes)
        for sp in (False, True):
            r = cloud_base_plane_sweep([a, b], [cam, cam], [SITE, pos(500, 0)], subpixel=sp)
            assert len(r.clouds) == 2
            errs.setdefault(sp, []).extend(abs(c.height_m - h) / h for c in r.clouds)
            assert all(c.diagnostics["median_altitude_m"] == pytest.approx(c.diagnostics["median_height_m"] + SITE[2])
                       for c in r.clouds)
    assert np.median(errs[True]) < 0.03 and max(errs[True]) < 0.05
    assert np.median(errs[True]) < 0.5 * np.median(errs[False])


def test_locate_clouds_shape_sigma_and_outline_plane():
    from allsky_core.geometry import georef

    cam = sky.camera("equidistant", 256)
    boxes = [([1200, -300, 1480], [1800, 300, 1900])]
    img = sky.render_boxes(cam, [0, 0, 0], boxes)
    (L,) = locate_clouds(img, cam, 1500.0, SITE, cloud_base_sigma_m=30.0)
    (Lo,) = locate_clouds(img, cam, 1500.0, SITE, cloud_base_sigma_m=30.0, outline_altitude_m=1580.0)
    h = 1500.0 - SITE[2]
    ratio = (1580.0 - SITE[2]) / h
    # Far edge and widths move out to the outline's plane together (ranges scale with the height).
    assert Lo.distance_m == pytest.approx(L.distance_m * ratio, rel=1e-6)
    assert Lo.width_eq24_m == pytest.approx(L.width_eq24_m * ratio, rel=1e-6)
    assert Lo.diagnostics["outline_scale"] == pytest.approx(ratio)
    # a box is as long as it is wide and its far outline is its base edge: the far-edge centre is right
    assert np.linalg.norm(L.centroid_enu_m[:2] - [1500.0, 0.0]) < 0.02 * 1500.0
    # The shape term scales with the cross-track width and enters the records' sigmas in quadrature.
    assert L.sigma_shape_along_m == pytest.approx(georef.SHAPE_SIGMA_ALONG * L.width_eq24_m)
    assert L.sigma_shape_across_m == pytest.approx(georef.SHAPE_SIGMA_ACROSS * L.width_eq24_m)
    assert L.sigma_position_m == pytest.approx(30.0 * L.distance_m / h)
    rec = {(r["method"], r["quantity"]): r for r in L.records("A")}
    assert rec[("georef_centroid", "cloud_distance_m")]["sigma"] == pytest.approx(
        math.hypot(L.sigma_position_m, L.sigma_shape_along_m))
    se = rec[("georef_centroid", "cloud_east_m")]["sigma"]
    sn = rec[("georef_centroid", "cloud_north_m")]["sigma"]
    assert math.hypot(se, sn) == pytest.approx(math.hypot(math.hypot(L.sigma_position_m, L.sigma_shape_along_m),
                                                          L.sigma_shape_across_m), rel=1e-9)
    w = rec[("eq24_cross_track", "cloud_width_m")]
    assert w["sigma"] == pytest.approx(L.width_eq24_m * math.hypot(L.sigma_position_m / L.distance_m,
                                                                   georef.SHAPE_SIGMA_WIDTH_REL))
    with pytest.raises(BelowHorizonError, match="not above the camera"):
        locate_clouds(img, cam, 1500.0, SITE, outline_altitude_m=10.0)


def test_plane_sweep_default_on_a_layer_falls_back_with_grey_level_outlines():
    # A continuous layer at 500 m has no usable far outline: the far-outline sweep rejects it and the
    # ZNCC sweep answers. The grey-level outline only refines the per-pixel heights; when the coarse
    # sweep also compared soft masks it accepted a false minimum here (+187 %).
    field = sky.plane_field(seed=5)
    cam = sky.camera("equidistant", 256)
    h = 500.0
    a = sky.render_plane(cam, [0, 0, 0], h, field)
    b = sky.render_plane(cam, [500, 0, 0], h, field)
    r = cloud_base_plane_sweep([a, b], [cam, cam], [SITE, pos(500, 0)])
    assert abs(r.altitude_m - SITE[2] - h) / h < 0.02


def _two_boxes(h):
    w = 0.35 * h
    return [([0.6 * h, 0.3 * h, h], [0.6 * h + w, 0.3 * h + w, 1.4 * h]),
            ([-0.9 * h - w, -0.5 * h - w, h], [-0.9 * h, -0.5 * h, 1.4 * h])]


def test_plane_sweep_edge_height_does_not_depend_on_the_station_altitude():
    # The far-outline sweep once put the other station's plane at h + station altitude: the height came out
    # low by the station altitude (22 m, 4.6 % of a 478 m base, on the rendered benchmark).
    cam = sky.camera("equidistant", 128)
    h = 1500.0
    a = sky.render_boxes(cam, [0, 0, 0], _two_boxes(h))
    b = sky.render_boxes(cam, [500, 0, 0], _two_boxes(h))
    heights = []
    for alt in (0.0, 400.0):
        site = (SITE[0], SITE[1], alt)
        r = cloud_base_plane_sweep([a, b], [cam, cam], [site, pymap3d.enu2geodetic(500, 0, 0, *site)])
        heights.append(sorted(c.height_m for c in r.clouds))
        assert all(c.altitude_m == pytest.approx(c.height_m + alt) for c in r.clouds)
    assert np.allclose(heights[0], heights[1], atol=1.0)
    assert all(abs(x - h) / h < 0.02 for x in heights[0])


def test_frame_station_is_the_station_moved_against_the_wind():
    # The cloud moved by W = v dt looks from P as it looked from P - W: the later frame is a station there.
    w = wind_displacement_m(8.0, 250.0, 60.0)
    fs = frame_station(SITE, 8.0, 250.0, 60.0)
    np.testing.assert_allclose(stations_enu([SITE, fs])[1], [-w[0], -w[1], 0.0], atol=1e-3)
    cam = sky.camera("equidistant", 128)
    boxes = _two_boxes(1500.0)
    moved = [(np.add(lo, [w[0], w[1], 0.0]), np.add(hi, [w[0], w[1], 0.0])) for lo, hi in boxes]
    later = sky.render_boxes(cam, [0, 0, 0], moved)
    assert np.array_equal(later, sky.render_boxes(cam, [-w[0], -w[1], 0.0], boxes))
    with pytest.raises(InputError, match="wind_speed_mps"):
        frame_station(SITE, 0.0, 250.0, 60.0)


def test_plane_sweep_with_later_frames_as_stations():
    # Two cameras and one later frame of each (the clouds moved by the wind) as four stations of one sweep:
    # every box base within 2.5 %, as with the pair alone.
    cam = sky.camera("equidistant", 128)
    h, v, wdir, dt = 1500.0, 8.0, 250.0, 60.0
    w = wind_displacement_m(v, wdir, dt)
    boxes = _two_boxes(h)
    moved = [(np.add(lo, [w[0], w[1], 0.0]), np.add(hi, [w[0], w[1], 0.0])) for lo, hi in boxes]
    imgs = [sky.render_boxes(cam, st, bx) for bx in (boxes, moved) for st in ([0, 0, 0], [500, 0, 0])]
    positions = [SITE, pos(500, 0), frame_station(SITE, v, wdir, dt), frame_station(pos(500, 0), v, wdir, dt)]
    r = cloud_base_plane_sweep(imgs, [cam] * 4, positions)
    assert len(r.clouds) == 2 and r.diagnostics["stations"] == "A+B+C+D"
    assert all(abs(c.height_m - h) / h < 0.025 for c in r.clouds)


def test_plane_sweep_frontier_pixels_on_boxes():
    # Box clouds at 128 px: every far outline is the base edge, but where the outline normal is across the
    # baseline (the north faces, |cos| ~ 0) a change of height slides the other view's outline along itself:
    # those per-pixel heights are noise. The quantile of all pixels was 4.6 % low on the north-east box at
    # 1500 m; the along-baseline pixels (default frontier_cos=0.8) give the base within 2.5 %, and each
    # cloud's 95 % interval holds it.
    cam = sky.camera("equidistant", 128)
    new, old = [], []
    for h in (1500.0, 2800.0):
        a = sky.render_boxes(cam, [0, 0, 0], _two_boxes(h))
        b = sky.render_boxes(cam, [500, 0, 0], _two_boxes(h))
        r = cloud_base_plane_sweep([a, b], [cam, cam], [SITE, pos(500, 0)])
        p = cloud_base_plane_sweep([a, b], [cam, cam], [SITE, pos(500, 0)], frontier_cos=None, edge_quantile=0.2)
        assert len(r.clouds) == len(p.clouds) == 2
        for c in r.clouds:
            assert c.diagnostics["n_frontier"] >= 8 and c.diagnostics["frontier_cos"] == 0.8
            assert abs(c.height_m - h) <= 1.96 * c.sigma_m
            assert not c.sigma_m < c.diagnostics["sigma_sampling_m"]  # sampling (NaN: too few tiles) + shape
            new.append(abs(c.height_m - h) / h)
        old.extend(abs(c.height_m - h) / h for c in p.clouds)
        assert all(c.diagnostics["n_frontier"] == 0 for c in p.clouds)
    assert max(new) < 0.025 and np.median(new) < 0.015
    assert max(old) > 0.04  # the all-pixel quantile on the same boxes


def test_plane_sweep_cloud_cut_by_the_zenith_limit():
    """A cloud deck over a 101 m pair, open to the east 300 m away, reaching beyond the sweep's
    70 deg zenith limit: the outline along that limit is the mask's end, not the cloud's, and keeps
    its direction from both stations (it matched best at the top of the sweep, so the cloud was
    rejected as a peak at the sweep's limit and no base came out). Only the real edge may count.
    The 15 % tolerance is the per-pixel lower quantile's low bias on a straight, uniform edge at
    this size (-6 to -10 % at 128 and 256 px), not a tuned figure."""
    h, res, ext = 1000.0, 10.0, 16000.0
    x = -ext / 2 + res * (np.arange(int(ext / res)) + 0.5)
    east, _ = np.meshgrid(x, x)
    field = {"alpha": np.clip((300.0 - east) / 20.0, 0, 1).astype(np.float32),
             "bright": np.full(east.shape, 215.0, np.float32), "origin": -ext / 2, "res": res}
    cam = sky.camera("equisolid", 128)
    a = sky.render_plane(cam, [0, 0, 0], h, field)
    b = sky.render_plane(cam, [101, 0, 0], h, field)
    r = cloud_base_plane_sweep([a, b], [cam, cam], [SITE, pos(101, 0)])
    assert r.diagnostics["target"] == "edge"
    assert len(r.clouds) == 1 and not r.clouds[0].diagnostics["at_sweep_limit"]
    assert abs(r.scene.height_m / h - 1) < 0.15, r.scene.height_m


def test_plane_sweep_resolved_peak_near_the_top_is_kept():
    """A disc cloud 3000 m up over a 101 m pair at 128 px: its parallax lies 0.9 map px from that of
    the sweep's 8 km limit, above the half pixel under which a coarse peak counts as at the limit,
    and the grey-level outline resolves it. The 5 % tolerance is the scale of the rendered
    benchmark's plane-sweep errors (median 1-3 %), not fitted to this case."""
    h, res, ext = 3000.0, 20.0, 40000.0
    x = -ext / 2 + res * (np.arange(int(ext / res)) + 0.5)
    east, north = np.meshgrid(x, x)
    alpha = np.clip((640.0 - np.hypot(east - 1290.0, north)) / 40.0, 0, 1).astype(np.float32)
    field = {"alpha": alpha, "bright": np.full(east.shape, 215.0, np.float32), "origin": -ext / 2, "res": res}
    cam = sky.camera("equisolid", 128)
    a = sky.render_plane(cam, [0, 0, 0], h, field)
    b = sky.render_plane(cam, [101, 0, 0], h, field)
    r = cloud_base_plane_sweep([a, b], [cam, cam], [SITE, pos(101, 0)])
    assert r.diagnostics["target"] == "edge" and len(r.clouds) == 1
    assert abs(r.scene.height_m / h - 1) < 0.05, r.scene.height_m
