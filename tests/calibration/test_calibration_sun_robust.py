"""Zero-click calibration when the sun is hidden, near a cloud, or the camera tilted.

Analytic images (calib_skysim, 128 px) test each check of the sun verification
(bloomed core, ring of the SPA zenith angle, agreement of frames) and the tilt
prior; one small render of a study scene (128 px, 4 spp, sensor noise, low
cumulus hiding the sun from one station) tests them together. Truth is read here
only, to score.
"""

import json
import math
import pathlib

import numpy as np
import pytest

import calib_skysim as S
from allsky_core import Camera
from allsky_core.calibration import auto_calibrate, detect_sun, sun_direction_enu, sun_zenith_azimuth
from allsky_core.calibration.model import tilt_vector_from_mount
from allsky_core.camera import enu_from_zenith_azimuth
from allsky_core.errors import NoDetectionError

LAT, LON, ALT = 53.28, -9.06, 20.0
UTC = "2026-06-21T15:00:00Z"
UTC2 = "2026-06-21T15:01:00Z"
SIZE = 128
SUN_DEG = 0.8  # analytic sun radius: a bloomed core of ~10 px at 128 px, like the renders


def spec(projection="equidistant", fov=180.0, size=SIZE):
    return {"projection": projection, "fov_deg": fov, "width": size, "height": size}


def _disk(img, centre, radius_px):
    """Paint a saturated disk (a bright cloud speck or a false sun) into a copy of ``img``."""
    out = img.copy()
    vv, uu = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    out[np.hypot(uu - centre[0], vv - centre[1]) <= radius_px] = 255
    return out


def _dh(cal, truth_deg):
    return (cal.values["heading_deg"] - truth_deg + 180.0) % 360.0 - 180.0


def test_hidden_sun_with_a_speck_on_the_ring_falls_back_to_the_compass():
    # A cloud hides the sun; a 2 x 2 px saturated cloud edge sits where the sun would be.
    cam = S.camera(heading_deg=40.0, size=SIZE)
    sun_px, _ = cam.project(sun_direction_enu(UTC, LAT, LON, ALT))
    img = S.render(cam, seed=1, ss=2)
    img[int(sun_px[1]) : int(sun_px[1]) + 2, int(sun_px[0]) : int(sun_px[0]) + 2] = 255
    with pytest.raises(NoDetectionError, match="smaller than 5 px.*compass_heading_deg"):
        auto_calibrate(img, spec(), UTC, LAT, LON, ALT)
    cal = auto_calibrate(img, spec(), UTC, LAT, LON, ALT, compass_heading_deg=41.0, compass_sigma_deg=1.0)
    assert cal.diagnostics["heading_source"].startswith("compass")
    assert cal.values["heading_deg"] == pytest.approx(41.0) and cal.sigma("heading_deg") == pytest.approx(1.0)
    # The tilt is unknown at FOV 180: the mounting prior (1 deg a component) is in the covariance.
    assert cal.sigma("tilt_east_deg") == pytest.approx(1.0) and cal.sigma("tilt_north_deg") == pytest.approx(1.0)


def test_a_round_saturated_blob_off_the_sun_ring_is_not_the_sun():
    # A bloomed-sun-sized blob 20 deg nearer the zenith than the SPA sun (a bright cloud) is rejected.
    cam = S.camera(heading_deg=40.0, size=SIZE)
    zen, az = sun_zenith_azimuth(UTC, LAT, LON, ALT)
    fake, _ = cam.project(enu_from_zenith_azimuth(math.radians(zen - 20.0), math.radians(az)))
    img = _disk(S.render(cam, seed=2, ss=2), fake, 2.0)
    with pytest.raises(NoDetectionError, match="SPA sun"):
        auto_calibrate(img, spec(), UTC, LAT, LON, ALT)
    # detect_sun alone, without the ring, would take it.
    assert np.hypot(*(detect_sun(img).pixel - fake)) < 0.5


def test_a_speck_of_a_sunlit_cloud_edge_about_a_hidden_sun_is_not_the_sun():
    # A cloud hides the sun; its sunlit edge saturates in specks about it, one of them a round
    # 13 px blob 3 deg from the sun (on the SPA ring): the shape checks take it, the clear ring does not.
    cam = S.camera(heading_deg=40.0, size=SIZE)
    zen, az = sun_zenith_azimuth(UTC, LAT, LON, ALT)
    fake, _ = cam.project(enu_from_zenith_azimuth(math.radians(zen), math.radians(az + 3.0 / math.sin(math.radians(zen)))))
    img = _disk(S.render(cam, seed=4, ss=2), fake, 2.0)
    for du, dv in ((4, 1), (-3, 3), (1, -4), (-4, -2)):  # the edge's other specks, 3-4 px (4-6 deg) away
        img[int(fake[1]) + dv, int(fake[0]) + du] = 255
    assert np.hypot(*(detect_sun(img).pixel - fake)) < 0.5  # without the ring it is taken
    with pytest.raises(NoDetectionError, match="hidden sun.*compass_heading_deg"):
        auto_calibrate(img, spec(), UTC, LAT, LON, ALT)
    # The same blob alone in clear sky is taken for the sun (3 deg off: the SPA ring lets it through).
    alone = _disk(S.render(cam, seed=4, ss=2), fake, 2.0)
    cal = auto_calibrate(alone, spec(), UTC, LAT, LON, ALT)
    assert cal.diagnostics["heading_source"] == "sun"


def test_a_ragged_speck_by_a_hidden_sun_is_not_a_sun_core():
    # A cloud hides the sun; a ragged 7 px patch of saturated cloud edge lies on the SPA ring 3 deg
    # from it, alone in its clear ring: round enough for the general shape check (0.43 >= 0.35),
    # not for a sun core (the saturated image of a disc: 0.55 of the lens's axis ratio there).
    cam = S.camera(heading_deg=40.0, size=SIZE)
    zen, az = sun_zenith_azimuth(UTC, LAT, LON, ALT)
    fake, _ = cam.project(enu_from_zenith_azimuth(math.radians(zen), math.radians(az + 3.0 / math.sin(math.radians(zen)))))
    img = S.render(cam, seed=4, ss=2)
    u, v = int(round(fake[0])), int(round(fake[1]))
    for du, dv in ((-1, 0), (0, 0), (1, 0), (-1, 1), (0, 1), (1, 1), (2, 0)):
        img[v + dv, u + du] = 255
    blob = detect_sun(img)
    assert blob.area_px == 7 and 0.35 <= blob.roundness < 0.55
    with pytest.raises(NoDetectionError, match="a sun core there is at least"):
        auto_calibrate(img, spec(), UTC, LAT, LON, ALT)
    cal = auto_calibrate(img, spec(), UTC, LAT, LON, ALT, compass_heading_deg=41.0, compass_sigma_deg=1.0)
    assert cal.diagnostics["heading_source"].startswith("compass")


def test_a_bloomed_sun_region_keeps_its_asymmetry_sigma():
    # The sun bloomed into a lopsided saturated region (a thin cloud over it lit from behind): the
    # sun pixel is the centre of the region's deepest part, and its error sigma is at least half
    # the region's asymmetry, not the 0.2 px quantisation of a symmetric core.
    from allsky_core.calibration.auto import CIRCUMSOLAR_RADIUS_DEG
    from allsky_core.calibration.sun import sun_quantisation_sigma_px

    cam = S.camera(heading_deg=40.0, size=SIZE)
    sun_px, _ = cam.project(sun_direction_enu(UTC, LAT, LON, ALT))
    img = _disk(S.render(cam, seed=5, ss=2), sun_px, 4.0)
    img = _disk(img, (sun_px[0] + 5.0, sun_px[1] + 1.0), 3.0)  # the lit cloud beside it
    circ_area = math.pi * (cam.lens.f_px * math.radians(CIRCUMSOLAR_RADIUS_DEG)) ** 2
    blob = detect_sun(img, circumsolar_area_px=circ_area)
    assert blob.area_px > circ_area
    assert blob.sigma_px > 2 * sun_quantisation_sigma_px(cam.lens, blob.pixel)
    # The lit cloud reaches beyond the circle about the region on one side only: the sky about it is
    # lopsided, as about a sunlit cloud over a hidden sun, and the calibration does not take it.
    with pytest.raises(NoDetectionError, match="lopsided"):
        auto_calibrate(img, spec(), UTC, LAT, LON, ALT)
    cal = auto_calibrate(img, spec(), UTC, LAT, LON, ALT, compass_heading_deg=41.0, compass_sigma_deg=1.0)
    assert cal.diagnostics["heading_source"].startswith("compass")


def test_a_bloomed_sun_region_less_round_than_a_disc_carries_its_extent(monkeypatch):
    # A round bloomed disc (the sun alone) keeps its asymmetry sigma; the same sun merged with a lit
    # cloud edge into a region less round than a disc is known only to lie in it: sigma >= its extent.
    from allsky_core.calibration import auto
    from allsky_core.calibration.auto import CIRCUMSOLAR_RADIUS_DEG, SUN_CORE_MIN_ROUNDNESS

    cam = S.camera(heading_deg=40.0, size=SIZE)
    sun_px, _ = cam.project(sun_direction_enu(UTC, LAT, LON, ALT))
    circ_px = cam.lens.f_px * math.radians(CIRCUMSOLAR_RADIUS_DEG)
    disc = _disk(S.render(cam, seed=5, ss=2), sun_px, circ_px + 0.8)
    merged = disc.copy()
    for k in (1, 2):  # a lit cloud edge trailing off the disc
        merged = _disk(merged, (sun_px[0] + circ_px + 2.0 * k, sun_px[1] + 0.5 * k), 2.0)
    round_sun = detect_sun(disc)
    ragged = detect_sun(merged)
    assert round_sun.roundness > 0.75 and ragged.roundness < SUN_CORE_MIN_ROUNDNESS
    one = auto_calibrate(disc, spec(), UTC, LAT, LON, ALT)
    assert one.diagnostics["sun_sigma_px"] < 0.5 * round_sun.extent_px
    # The trailing edge leaves the sky about the region lopsided: not taken for the sun.
    with pytest.raises(NoDetectionError, match="lopsided"):
        auto_calibrate(merged, spec(), UTC, LAT, LON, ALT)
    # Without that check, the ragged region is taken with its extent as sigma.
    monkeypatch.setattr(auto, "SUN_RING_MAX_ASYMMETRY", None)
    two = auto_calibrate(merged, spec(), UTC, LAT, LON, ALT)
    assert two.diagnostics["sun_sigma_px"] >= ragged.extent_px > 1.0
    assert abs(_dh(two, 40.0)) <= 1.96 * two.sigma("heading_deg")


def test_a_glowing_cloud_by_a_hidden_sun_is_not_the_sun():
    # A thin cloud over the sun glows in forward scattering: a round saturated patch of it (here a
    # 7 px disc, as round as a sun core) lies beside the sun, which shows only as a 2 x 2 px speck
    # within the patch's clear ring. The cloud fills one side of the patch's surroundings, the sky
    # the other: the brightness about it is lopsided, and it is not taken for the sun. The same
    # disc alone in clear sky is.
    from allsky_core.calibration.auto import SUN_RING_MAX_ASYMMETRY
    from allsky_core.calibration.sun import ring_asymmetry

    cam = S.camera(heading_deg=40.0, size=SIZE)
    zen, az = sun_zenith_azimuth(UTC, LAT, LON, ALT)
    sun_px, _ = cam.project(sun_direction_enu(UTC, LAT, LON, ALT))
    glow, _ = cam.project(enu_from_zenith_azimuth(math.radians(zen), math.radians(az + 3.0 / math.sin(math.radians(zen)))))
    clear = _disk(S.render(cam, seed=6, ss=2), glow, 1.5)
    cloudy = clear.copy()
    vv, uu = np.mgrid[0 : SIZE, 0 : SIZE]
    side = (uu - glow[0]) * (sun_px[0] - glow[0]) + (vv - glow[1]) * (sun_px[1] - glow[1]) > -2.0
    near = np.hypot(uu - glow[0], vv - glow[1]) < 12.0
    cloudy[side & near & (cloudy.min(axis=2) < 250)] = 238  # the glowing cloud, bright but not saturated
    cloudy[int(sun_px[1]) : int(sun_px[1]) + 2, int(sun_px[0]) : int(sun_px[0]) + 2] = 255
    ring_px = 3.0
    assert ring_asymmetry(clear, glow, 1.5 + ring_px) < SUN_RING_MAX_ASYMMETRY < ring_asymmetry(cloudy, glow, 1.5 + ring_px)
    cal = auto_calibrate(clear, spec(), UTC, LAT, LON, ALT)
    assert cal.diagnostics["heading_source"] == "sun"
    with pytest.raises(NoDetectionError, match="lopsided|hidden sun"):
        auto_calibrate(cloudy, spec(), UTC, LAT, LON, ALT)


def test_ring_asymmetry_reads_only_valid_sectors():
    from allsky_core.calibration.sun import RING_MIN_VALID_SHARE, ring_asymmetry

    img = np.full((64, 64, 3), 100, np.uint8)
    img[:, 40:] = 200  # brighter on one side
    assert ring_asymmetry(img, (32.0, 32.0), 5.0) == pytest.approx(0.0)
    assert ring_asymmetry(img, (36.0, 32.0), 6.0) > 0.5
    valid = np.zeros((64, 64), bool)
    valid[:, : 32] = True  # half the circle outside: no verdict
    assert 0.5 < RING_MIN_VALID_SHARE and math.isnan(ring_asymmetry(img, (32.0, 32.0), 5.0, valid))


def test_disc_axis_ratio_of_the_projections():
    from allsky_core.calibration.auto import disc_axis_ratio
    from allsky_core.lens import Lens

    def at(projection, zen_deg):
        lens = Lens(projection=projection, width=512, height=512, cx=256.0, cy=256.0, f_px=150.0, fov_deg=180.0)
        return disc_axis_ratio(lens, (256.0 + float(lens.radius(math.radians(zen_deg))), 256.0))

    # dr/dtheta against r / sin(theta): cos^2(theta/2) for equisolid, theta/sin(theta) for equidistant
    assert at("equisolid", 85.0) == pytest.approx(math.cos(math.radians(42.5)) ** 2, rel=1e-6)
    assert at("equidistant", 85.0) == pytest.approx(math.sin(math.radians(85.0)) / math.radians(85.0), rel=1e-6)
    assert at("stereographic", 85.0) == pytest.approx(1.0)
    assert at("equisolid", 0.0) == 1.0


def test_a_false_sun_on_the_ring_is_outvoted_by_a_second_frame():
    cam = S.camera(heading_deg=40.0, size=SIZE)
    zen, az = sun_zenith_azimuth(UTC, LAT, LON, ALT)
    sd2 = sun_direction_enu(UTC2, LAT, LON, ALT)
    # Frame 0: the sun is hidden, a blob lies on the ring 90 deg of azimuth away. Frame 1: the sun.
    fake, _ = cam.project(enu_from_zenith_azimuth(math.radians(zen), math.radians(az + 90.0)))
    f0 = _disk(S.render(cam, seed=3, ss=2), fake, 2.0)
    f1 = S.render(cam, seed=4, ss=2, sun_dir=sd2, sun_radius_deg=SUN_DEG)
    alone = auto_calibrate(f0, spec(), UTC, LAT, LON, ALT)  # one frame cannot tell: 90 deg off
    assert abs(abs(_dh(alone, 40.0)) - 90.0) < 3.0
    with pytest.raises(NoDetectionError, match="disagree"):
        auto_calibrate(f0, spec(), UTC, LAT, LON, ALT, extra_frames=[(f1, UTC2)])
    # A hidden sun in frame 0 and a visible one in frame 1: frame 1 gives the heading.
    f0_hidden = S.render(cam, seed=3, ss=2)
    cal = auto_calibrate(f0_hidden, spec(), UTC, LAT, LON, ALT, extra_frames=[(f1, UTC2)])
    assert cal.diagnostics["sun_frames"] == [1]
    assert abs(_dh(cal, 40.0)) <= 3 * cal.sigma("heading_deg")


def test_two_frames_with_the_sun_are_combined():
    cam = S.camera("equisolid", 190.0, heading_deg=-12.0, size=SIZE)
    imgs = [S.render(cam, seed=5 + i, ss=2, sun_dir=sun_direction_enu(t, LAT, LON, ALT), sun_radius_deg=SUN_DEG)
            for i, t in enumerate((UTC, UTC2))]
    one = auto_calibrate(imgs[0], spec("equisolid", 190.0), UTC, LAT, LON, ALT)
    two = auto_calibrate(imgs[0], spec("equisolid", 190.0), UTC, LAT, LON, ALT, extra_frames=[(imgs[1], UTC2)])
    assert two.diagnostics["sun_frames"] == [0, 1] and two.diagnostics["heading_source"] == "sun (2 frames)"
    assert two.sigma("heading_deg") < one.sigma("heading_deg")
    assert abs(_dh(two, -12.0)) <= 3 * two.sigma("heading_deg")


def test_tilt_prior_standard_errors_are_consistent_over_seeds():
    """16 tilted cameras (tilt drawn from the 1 deg prior), FOV 180, 128 px: z-scores of heading and tilt.

    Measured (16 seeds): z std heading 0.67, tilt east 0.96, tilt north 0.69 (the sun-centroid sigma
    is conservative); heading sigma 1.35 deg (the unknown tilt across the sun's azimuth).
    """
    rng = np.random.default_rng(0)
    sd = sun_direction_enu(UTC, LAT, LON, ALT)
    z = []
    for seed in range(16):
        te, tn = rng.normal(0.0, 1.0, 2)
        cam = S.camera(size=SIZE, heading_deg=float(rng.uniform(0, 360)), tilt_deg=math.hypot(te, tn),
                       tilt_azimuth_deg=math.degrees(math.atan2(te, tn)))
        cal = auto_calibrate(S.render(cam, seed=seed, ss=2, sun_dir=sd, sun_radius_deg=SUN_DEG), spec(), UTC,
                             LAT, LON, ALT)
        v, se = cal.values, cal.standard_errors
        tte, ttn = tilt_vector_from_mount(cam.mount)
        z.append([_dh(cal, cam.mount.heading_deg) / se["heading_deg"],
                  (v["tilt_east_deg"] - tte) / se["tilt_east_deg"], (v["tilt_north_deg"] - ttn) / se["tilt_north_deg"]])
        zp, _ = cam.project(np.array([0.0, 0.0, 1.0]))
        # The zenith pixel follows the estimated tilt: off by f * tilt error.
        dt = math.radians(math.hypot(v["tilt_east_deg"] - tte, v["tilt_north_deg"] - ttn))
        assert math.hypot(*(cal.zenith_pixel - zp)) == pytest.approx(cam.lens.f_px * dt, abs=0.3)
    std = np.std(np.array(z), axis=0)
    assert np.all((std > 0.5) & (std < 1.5)), std
    assert np.all(np.abs(np.mean(z, axis=0)) < 0.6), np.mean(z, axis=0)


def test_smaller_tilt_prior_gives_smaller_heading_sigma():
    cam = S.camera(size=SIZE, heading_deg=10.0)
    img = S.render(cam, seed=7, ss=2, sun_dir=sun_direction_enu(UTC, LAT, LON, ALT), sun_radius_deg=SUN_DEG)
    loose = auto_calibrate(img, spec(), UTC, LAT, LON, ALT)
    tight = auto_calibrate(img, spec(), UTC, LAT, LON, ALT, tilt_prior_sigma_deg=0.1)
    assert tight.sigma("heading_deg") < 0.6 * loose.sigma("heading_deg")
    assert tight.sigma("tilt_east_deg") <= 0.1 + 1e-9
    assert abs(_dh(tight, 10.0)) <= 3 * tight.sigma("heading_deg")


# -- one small rendered study scene ----------------------------------------------------


@pytest.fixture(scope="module")
def study_render(tmp_path_factory):
    """pair.toml at 128 px, 4 spp, FOV 190, tilt 2 deg, cloud base 500 m, seed 1 (about 6 s).

    A cumulus hides the sun from station B in frame 0 (the previous detector took a cloud speck
    there for the sun: heading off by 126 deg with a 1 deg sigma).
    """
    import tomllib

    from synth.harness.factors import apply_scene_factors
    from allsky_core.io import read_image
    from synth.render import render_scene

    root = pathlib.Path(__file__).resolve().parents[2]
    base = tomllib.loads((root / "scenes" / "studies" / "scenes" / "pair.toml").read_text())
    scene = apply_scene_factors(base, {"fov_deg": 190.0, "tilt_deg": 2.0, "seed": 1, "cloud_base_m": 500})
    out = render_scene(scene, tmp_path_factory.mktemp("study") / "pair", size=SIZE, spp=4, progress=False)
    stations = {}
    for name in ("A", "B"):
        d = out / name
        obs = json.loads((d / "observation.json").read_text())
        truth = json.loads((d / "truth" / "truth.json").read_text())
        stations[name] = (obs, Camera.from_dict(truth["camera"]), [read_image(d / f["image"]) for f in obs["frames"]])
    return stations


def _auto(obs, images, i, **kw):
    p = obs["position"]
    return auto_calibrate(images[i], obs["lens"], obs["frames"][i]["utc"], p["latitude_deg"], p["longitude_deg"],
                          p["altitude_m"], **kw)


def test_rendered_study_scene_sun_hidden_or_right(study_render):
    outcomes = []
    for name, (obs, cam, images) in study_render.items():
        for i in range(len(images)):
            try:
                cal = _auto(obs, images, i)
            except NoDetectionError as exc:
                assert "compass_heading_deg" in str(exc)
                outcomes.append((name, i, "hidden"))
                continue
            dh = _dh(cal, cam.mount.heading_deg)
            assert abs(dh) <= 3 * cal.sigma("heading_deg") and abs(dh) <= 1.5, (name, i, dh)
            outcomes.append((name, i, "sun"))
            # Horizon radius (goal 0.2 %; measured -0.13 to +0.03 % here) and tilt from the horizon ring.
            assert abs(cal.values["f_px"] / cam.lens.f_px - 1) <= 0.002
            te, tn = tilt_vector_from_mount(cam.mount)
            s_t = math.hypot(cal.sigma("tilt_east_deg"), cal.sigma("tilt_north_deg"))
            assert math.hypot(cal.values["tilt_east_deg"] - te, cal.values["tilt_north_deg"] - tn) <= 3 * s_t
    assert ("B", 0, "hidden") in outcomes and ("A", 0, "sun") in outcomes


def test_rendered_study_scene_two_frames(study_render):
    for name, (obs, cam, images) in study_render.items():
        extra = [(images[1], obs["frames"][1]["utc"])]
        cal = _auto(obs, images, 0, extra_frames=extra)
        assert cal.diagnostics["heading_source"].startswith("sun")
        dh = _dh(cal, cam.mount.heading_deg)
        assert abs(dh) <= 3 * cal.sigma("heading_deg") and abs(dh) <= 1.0, (name, dh)


def test_extra_frames_must_be_image_utc_pairs():
    from allsky_core.errors import ImageShapeError, InputError

    cam = S.camera(size=SIZE)
    img = S.render(cam, seed=8, ss=1, sun_dir=sun_direction_enu(UTC, LAT, LON, ALT), sun_radius_deg=SUN_DEG)
    with pytest.raises(InputError, match=r"extra_frames\[0\].*pair"):
        auto_calibrate(img, spec(), UTC, LAT, LON, ALT, extra_frames=[img])
    with pytest.raises(ImageShapeError, match=r"extra_frames\[0\] image"):
        auto_calibrate(img, spec(), UTC, LAT, LON, ALT, extra_frames=[(img[:64], UTC2)])


def test_close_frames_do_not_average_down_the_common_sun_error():
    # Two frames a minute apart put the sun on nearly the same pixels: their centroid errors are
    # common, so the second frame must not shrink the heading's standard error by sqrt(2).
    cam = S.camera("equisolid", 190.0, heading_deg=-12.0, size=SIZE)
    imgs = [S.render(cam, seed=5 + i, ss=2, sun_dir=sun_direction_enu(t, LAT, LON, ALT), sun_radius_deg=SUN_DEG)
            for i, t in enumerate((UTC, UTC2))]
    one = auto_calibrate(imgs[0], spec("equisolid", 190.0), UTC, LAT, LON, ALT)
    two = auto_calibrate(imgs[0], spec("equisolid", 190.0), UTC, LAT, LON, ALT, extra_frames=[(imgs[1], UTC2)])
    assert two.sigma("heading_deg") > 0.9 * one.sigma("heading_deg")
    assert two.sigma("tilt_east_deg") > 0.9 * one.sigma("tilt_east_deg")


def test_sun_observation_correlation_is_a_correlation_matrix():
    from allsky_core.calibration.auto import SUN_COMMON_FRACTION, sun_observation_correlation

    rho = sun_observation_correlation([[10.0, 10.0], [10.2, 10.1], [40.0, 10.0]])
    assert np.allclose(np.diag(rho), 1.0) and np.allclose(rho, rho.T)
    assert rho[0, 1] > 0.9 * SUN_COMMON_FRACTION  # a fifth of a pixel apart: nearly the same error
    assert rho[0, 2] < 1e-6  # 30 px apart: independent
    assert np.all(np.linalg.eigvalsh(rho) > 0)
