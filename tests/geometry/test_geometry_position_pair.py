"""Two-camera cloud location (``georef.locate_clouds_pair``) on analytic renders.

An ellipsoidal cloud elongated along the first camera's line of sight: the
one-camera far-edge centre (``far - width/2``) assumes a footprint as long as
it is wide and falls short of the truth by half the excess length; the second
camera's tangent-plane bisector sees the length from the side
(``centre="tangent"``). The default ``centre="rays"`` triangulates the two
views' silhouette-centroid rays: exact for a centrally symmetric cloud seen
from far, and without the base height.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pymap3d
import pytest

from allsky_core.errors import DegenerateGeometryError, ImageShapeError, InputError, NoOverlapError
from allsky_core.geometry import georef
from allsky_core.geometry.georef import NoPartnerCloudError, locate_clouds, locate_clouds_pair

import geometry_skysim as sky

SITE0 = (53.28, -9.06, 0.0)
_lat, _lon, _ = pymap3d.enu2geodetic(500.0, 0.0, 0.0, *SITE0)
SITE_B = (float(_lat), float(_lon), 0.0)


def render_ellipsoid(cam, station_enu, centre, base_m, a_m, b_m, height_m, azimuth_deg=0.0, ss=2, half=True):
    """uint8 RGB image of a half-ellipsoid cloud above ``base_m``: semi-axes ``a_m`` along
    ``azimuth_deg`` (clockwise from north), ``b_m`` across it, ``height_m`` up; base grey 150, top white 235.
    ``half=False``: the whole ellipsoid, centred at ``base_m``."""
    o = np.asarray(station_enu, float) - [centre[0], centre[1], base_m]
    az = math.radians(azimuth_deg)
    ax_a = np.array([math.sin(az), math.cos(az), 0.0])  # major axis (east, north)
    ax_b = np.array([math.cos(az), -math.sin(az), 0.0])
    scale = np.array([a_m, b_m, height_m])

    def to_unit(v):
        return np.stack([v @ ax_a, v @ ax_b, v[..., 2]], axis=-1) / scale

    ou = to_unit(o)

    def shade(d, valid):
        col = np.where(valid[..., None], sky.SKY, 0.0)
        du_ = to_unit(d)
        with np.errstate(divide="ignore", invalid="ignore"):
            tb = -ou[2] / du_[..., 2]
            xb, yb = ou[0] + tb * du_[..., 0], ou[1] + tb * du_[..., 1]
            base_hit = valid & (tb > 0) & (xb**2 + yb**2 <= 1.0)
            a = np.sum(du_**2, axis=-1)
            b = 2 * np.sum(ou * du_, axis=-1)
            c = float(ou @ ou) - 1.0
            disc = b * b - 4 * a * c
            t = (-b - np.sqrt(disc)) / (2 * a)
            z = ou[2] + t * du_[..., 2]
            top_hit = valid & (disc >= 0) & (t > 0) & ((z >= 0) | (not half))
        col = np.where(top_hit[..., None], 235.0, col)
        return np.where((base_hit & half)[..., None], 150.0, col)

    return sky.supersample(cam, ss, shade)


def _mask(img):
    return img[..., 0] > 100  # sky red is 60, cloud faces 150-235


@pytest.fixture(scope="module")
def elongated():
    cam = sky.camera("equidistant", 160)
    centre = (0.0, 800.0)  # due north of A; B sees it 32 deg off A's line of sight
    kw = dict(centre=centre, base_m=1000.0, a_m=400.0, b_m=200.0, height_m=300.0, azimuth_deg=0.0)
    ia = render_ellipsoid(cam, [0.0, 0.0, 0.0], **kw)
    ib = render_ellipsoid(cam, [500.0, 0.0, 0.0], **kw)
    return cam, ia, ib, np.array(centre)


def test_pair_beats_one_camera_on_an_elongated_cloud(elongated):
    cam, ia, ib, centre = elongated
    ma, mb = _mask(ia), _mask(ib)
    one = locate_clouds(ia, cam, 1000.0, SITE0, mask=ma)
    pair = locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], masks=(ma, mb), centre="tangent")
    assert len(one) == len(pair) == 1
    e1 = np.linalg.norm(one[0].centroid_enu_m[:2] - centre)
    e2 = np.linalg.norm(pair[0].centroid_enu_m[:2] - centre)
    # one camera: the far edge (1200 m) minus half the cross-track width (200 m) = 1000 m, 200 m long
    assert e1 > 150.0
    assert e2 < 0.7 * e1
    d = pair[0].diagnostics
    assert d["centroid"] == "pair_tangent" and d["partner_cloud"] == "B:1"
    # the bisectors are those of the vertical planes through each station tangent to the base ellipse
    # (the widest section of a half-ellipsoid): A's is due north, B's from the ellipse's extreme azimuths
    phi = np.linspace(0.0, 2 * np.pi, 20001)
    az_b = np.degrees(np.arctan2(200.0 * np.cos(phi) - 500.0, 800.0 + 400.0 * np.sin(phi)))
    assert d["view_angle_deg"] == pytest.approx(-0.5 * (az_b.min() + az_b.max()), abs=1.0)
    assert d["one_camera_enu_m"] == pytest.approx(one[0].centroid_enu_m[:2].tolist())
    # the least-squares errors: the second view shortens the along-track sigma, not below the
    # cross-track one of a single bisector, and the records carry them
    assert 0 < pair[0].sigma_shape_along_m < one[0].sigma_shape_along_m
    recs = {r["quantity"]: r for r in pair[0].records("A")}
    assert recs["cloud_distance_m"]["estimate"] == pytest.approx(pair[0].distance_m)
    assert recs["cloud_distance_m"]["sigma"] == pytest.approx(pair[0].sigma_shape_along_m)


def test_pair_matches_one_camera_on_a_round_dome():
    # a round cloud: both locations are right; the pair must not make it worse
    cam = sky.camera("equidistant", 128)
    centre = (-300.0, 900.0)
    kw = dict(centre=centre, base_m=1000.0, a_m=250.0, b_m=250.0, height_m=250.0)
    ia = render_ellipsoid(cam, [0.0, 0.0, 0.0], **kw)
    ib = render_ellipsoid(cam, [500.0, 0.0, 0.0], **kw)
    one = locate_clouds(ia, cam, 1000.0, SITE0, mask=_mask(ia))[0]
    pair = locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], masks=(_mask(ia), _mask(ib)),
                              centre="tangent")[0]
    rng = math.hypot(*centre)
    e1 = np.linalg.norm(one.centroid_enu_m[:2] - centre) / rng
    e2 = np.linalg.norm(pair.centroid_enu_m[:2] - centre) / rng
    assert e2 < 0.02
    assert e2 <= e1 + 0.005


def _direction(frm, to):
    d = np.asarray(to, float) - np.asarray(frm, float)
    return d / np.linalg.norm(d)


@pytest.mark.parametrize("axes_m, tol", [((200.0, 200.0, 200.0), 0.015), ((400.0, 200.0, 200.0), 0.06)])
def test_rays_centre_of_a_whole_ellipsoid(axes_m, tol):
    # A sees the cloud along its long axis; its far-edge centre and the tangent planes miss the
    # length, the centroid rays do not need it. Perspective pulls each view's centroid toward the
    # cloud's near end: 0.9 % of the range on the sphere, 5 % on the 2:1 ellipsoid (measured).
    cam = sky.camera("equidistant", 160)
    centre = (0.0, 800.0)
    kw = dict(centre=centre, base_m=1200.0, a_m=axes_m[0], b_m=axes_m[1], height_m=axes_m[2], half=False)
    ia = render_ellipsoid(cam, [0.0, 0.0, 0.0], **kw)
    ib = render_ellipsoid(cam, [500.0, 0.0, 0.0], **kw)
    masks = (_mask(ia), _mask(ib))
    rays = locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], masks=masks)[0]
    tangent = locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], masks=masks, centre="tangent")[0]
    rng = math.hypot(*centre)
    e_rays = np.linalg.norm(rays.centroid_enu_m[:2] - centre) / rng
    e_tan = np.linalg.norm(tangent.centroid_enu_m[:2] - centre) / rng
    assert e_rays < tol
    if axes_m[0] > axes_m[1]:
        assert e_rays < 0.5 * e_tan  # the tangent-plane centre is 13 % short here
    d = rays.diagnostics
    assert d["centroid"] == "pair_rays" and d["partner_cloud"] == "B:1"
    assert d["tangent_enu_m"] == pytest.approx(tangent.centroid_enu_m[:2].tolist())
    # the triangulated point is inside the cloud, near its centre; the rays nearly meet
    assert abs(d["ray_point_up_m"] - 1200.0) < 25.0
    assert d["ray_miss_m"] < 5.0
    c3 = [centre[0], centre[1], 1200.0]
    gamma = math.degrees(math.acos(_direction([0, 0, 0], c3) @ _direction([500.0, 0, 0], c3)))
    assert d["ray_angle_deg"] == pytest.approx(gamma, abs=1.0)
    # the centre stays on the given base plane; the base does not enter its sigma
    assert rays.centroid_enu_m[2] == pytest.approx(1000.0)
    assert rays.sigma_position_m == 0.0
    g = math.radians(d["ray_angle_deg"])
    assert rays.sigma_shape_along_m == pytest.approx(
        math.hypot(2 * d["ray_miss_m"], georef.RAY_SIGMA_ALONG * rays.width_eq24_m) / math.sin(g))
    assert rays.sigma_shape_across_m == pytest.approx(
        math.hypot(d["ray_miss_m"], georef.RAY_SIGMA_ACROSS * rays.width_eq24_m))


def test_rays_centre_does_not_use_the_base(elongated):
    cam, ia, ib, _ = elongated
    masks = (_mask(ia), _mask(ib))
    lo = locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], masks=masks)[0]
    hi = locate_clouds_pair([ia, ib], [cam, cam], 1100.0, [SITE0, SITE_B], masks=masks)[0]
    assert hi.centroid_enu_m[:2] == pytest.approx(lo.centroid_enu_m[:2], abs=1e-6)
    assert hi.centroid_enu_m[2] == pytest.approx(1100.0)


def test_rays_near_parallel_keep_the_tangent_centre(elongated, monkeypatch):
    cam, ia, ib, _ = elongated
    masks = (_mask(ia), _mask(ib))
    tangent = locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], masks=masks, centre="tangent")[0]
    monkeypatch.setattr(georef, "RAY_MIN_ANGLE_DEG", 90.0)
    kept = locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], masks=masks)[0]
    assert kept.diagnostics["centroid"] == "pair_tangent" and "ray_angle_deg" not in kept.diagnostics
    assert kept.centroid_enu_m.tolist() == pytest.approx(tangent.centroid_enu_m.tolist())


def test_bad_centre_raises(elongated):
    cam, ia, ib, _ = elongated
    with pytest.raises(InputError, match=r"centre: expected 'rays' or 'tangent', got 'middle'"):
        locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], centre="middle")


def test_no_common_cloud_raises(elongated):
    cam, ia, _, _ = elongated
    # B sees another cloud, south of the baseline: nothing of A's cloud in B's mask
    ib = render_ellipsoid(cam, [500.0, 0.0, 0.0], centre=(500.0, -900.0), base_m=1000.0, a_m=200.0, b_m=200.0,
                          height_m=200.0)
    with pytest.raises(NoPartnerCloudError, match=r"images\[1\] \(B\).*overlaps"):
        locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], masks=(_mask(ia), _mask(ib)))
    assert issubclass(NoPartnerCloudError, NoOverlapError)
    # the same cloud, merged in B's mask into a region several times its size: not paired either
    _, _, ib_same, _ = elongated
    big = cv2.dilate(_mask(ib_same).astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    with pytest.raises(NoPartnerCloudError, match="similar area"):
        locate_clouds_pair([ia, ib_same], [cam, cam], 1000.0, [SITE0, SITE_B], masks=(_mask(ia), big))


def test_zero_baseline_raises(elongated):
    cam, ia, ib, _ = elongated
    with pytest.raises(DegenerateGeometryError, match="baseline"):
        locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE0], masks=(_mask(ia), _mask(ib)))


def test_bad_shapes_and_counts_raise(elongated):
    cam, ia, ib, _ = elongated
    with pytest.raises(ImageShapeError, match=r"images\[1\] \(B\).*128x128 px.*160x160"):
        locate_clouds_pair([ia, ib[:128, :128]], [cam, cam], 1000.0, [SITE0, SITE_B])
    with pytest.raises(ImageShapeError, match=r"masks\[1\]"):
        locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], masks=(_mask(ia), _mask(ib)[:100]))
    with pytest.raises(InputError, match="expected two of each"):
        locate_clouds_pair([ia], [cam], 1000.0, [SITE0])


def test_harness_sigma_of_the_rays_centre_leaves_out_the_base(elongated):
    # the harness propagates the base sigma into a far-edge position, not into a triangulated one
    from types import SimpleNamespace

    from allsky_core.pipeline.location import _location_sigmas

    cam, ia, ib, _ = elongated
    masks = (_mask(ia), _mask(ib))
    ctx = SimpleNamespace(calibrations={"A": cam, "B": cam})
    st = SimpleNamespace(name="A", altitude_m=0.0)
    for centre, grows in (("rays", False), ("tangent", True)):
        loc = locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], masks=masks, centre=centre)[0]
        r0 = _location_sigmas(ctx, st, loc, 0.0)["cloud_distance_m"]
        r50 = _location_sigmas(ctx, st, loc, 50.0)["cloud_distance_m"]
        assert (r50 > r0 + 10.0) is grows
        assert r0 == pytest.approx(loc.sigma_shape_along_m)  # a plain camera: no calibration term


def test_cloud_without_partner_keeps_its_one_camera_location(elongated):
    # A sees a second cloud that B does not: it keeps A's far-edge location, and says so
    cam, ia, ib, _ = elongated
    other = render_ellipsoid(cam, [0.0, 0.0, 0.0], centre=(-900.0, -300.0), base_m=1000.0, a_m=200.0, b_m=200.0,
                             height_m=200.0)
    ia2 = np.maximum(ia, other)
    one = {L.cloud: L for L in locate_clouds(ia2, cam, 1000.0, SITE0, mask=_mask(ia2))}
    pair = locate_clouds_pair([ia2, ib], [cam, cam], 1000.0, [SITE0, SITE_B], masks=(_mask(ia2), _mask(ib)))
    modes = sorted((L.diagnostics["centroid"], L.diagnostics["partner_cloud"]) for L in pair)
    assert modes == [("far_edge", None), ("pair_rays", "B:1")]
    alone = next(L for L in pair if L.diagnostics["partner_cloud"] is None)
    assert alone.centroid_enu_m.tolist() == pytest.approx(one[alone.cloud].centroid_enu_m.tolist())


def test_rays_keep_the_part_both_views_segment(monkeypatch):
    # A sphere 35 deg from A's zenith and 50 deg from B's, both views cut at 52 deg: B segments
    # only the near part. Untrimmed, A's centroid ray (whole cloud) and B's (near part) are not
    # the same point of the cloud; trimmed, A keeps only what B's view holds too.
    cam = sky.camera("equidistant", 160)
    centre = (-700.0, 0.0)
    kw = dict(centre=centre, base_m=1000.0, a_m=200.0, b_m=200.0, height_m=200.0, half=False)
    ia = render_ellipsoid(cam, [0.0, 0.0, 0.0], **kw)
    ib = render_ellipsoid(cam, [500.0, 0.0, 0.0], **kw)
    masks = (_mask(ia), _mask(ib))
    args = ([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B])
    whole = locate_clouds_pair(*args, masks=masks)[0]
    trimmed = locate_clouds_pair(*args, masks=masks, max_zenith_deg=52.0)[0]
    monkeypatch.setattr(georef, "_seen_by_other", lambda region, *a: region)
    untrimmed = locate_clouds_pair(*args, masks=masks, max_zenith_deg=52.0)[0]
    cut_a, cut_b = trimmed.diagnostics["ray_trimmed_px"]
    assert cut_a > 0.05 * masks[0].sum() and cut_b == 0
    assert whole.diagnostics["ray_trimmed_px"] == [0, 0]
    err = {name: np.linalg.norm(loc.centroid_enu_m[:2] - centre) for name, loc in
           (("trimmed", trimmed), ("untrimmed", untrimmed), ("whole", whole))}
    assert err["whole"] < 0.015 * 700.0
    # trimmed: the centroid of the part both segment (26 m off, measured; untrimmed 172 m)
    assert err["trimmed"] < 0.05 * 700.0 < err["untrimmed"]
    assert abs(trimmed.diagnostics["ray_point_up_m"] - 1200.0) < 200.0
    # its sigma holds the trimmed fraction's shift, and the interval the truth
    f = cut_a / masks[0].sum()
    assert trimmed.sigma_shape_across_m >= f / (1 - f) * 0.5 * trimmed.width_eq24_m
    assert err["trimmed"] < 1.96 * math.hypot(trimmed.sigma_shape_along_m, trimmed.sigma_shape_across_m)


def test_camera_aware_segmentation_by_name(elongated):
    # clear_sky_fit needs the camera and the sun; the geometry estimators pass both, so it can be
    # named like the image-only methods (the harness's default segmentation)
    from allsky_core.cloudiness import segment
    from allsky_core.cloudiness.masks import sun_position
    from allsky_core.geometry._common import cloud_mask, view_mask

    cam, ia, ib, centre = elongated
    utc = "2026-06-21T11:00:00Z"
    m = cloud_mask(ia, cam, "clear_sky_fit", 75.0, utc, SITE0, 0.0)
    sz, sa = sun_position(utc, *SITE0)
    direct = segment(ia, method="clear_sky_fit", valid_mask=view_mask(cam, 75.0), camera=cam,
                     sun_zenith_deg=float(sz), sun_azimuth_deg=float(sa))
    assert np.array_equal(m, direct)
    assert (m ^ _mask(ia)).sum() < 0.05 * _mask(ia).sum()  # mixed pixels at the edge go either way
    by_name = locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], segmentation="clear_sky_fit",
                                 utc=utc, sun_exclusion_deg=0.0)[0]
    exact = locate_clouds_pair([ia, ib], [cam, cam], 1000.0, [SITE0, SITE_B], masks=(_mask(ia), _mask(ib)))[0]
    assert by_name.centroid_enu_m[:2] == pytest.approx(exact.centroid_enu_m[:2], abs=0.005 * np.linalg.norm(centre))
