"""Per-frame masks shared by the estimators, and the sigma of the geometry records (estimator (+) calibration)."""

import math

import numpy as np
import pytest

from allsky_core.errors import InputError
from allsky_core.pipeline import uncertainty as hu
from allsky_core.pipeline import EstimateOptions, estimate_scene
from allsky_core.pipeline.masks import FRAME_MASK_METHOD, FrameMasks
from allsky_core.pipeline.observation import load_observation
from allsky_core.pipeline.records import Z95


def test_frame_mask_lookup_returns_the_stored_mask_within_the_valid_pixels():
    from allsky_core.cloudiness import segment

    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (16, 20, 3), dtype=np.uint8)
    mask = rng.random((16, 20)) > 0.5
    valid = np.zeros((16, 20), bool)
    valid[4:12] = True
    with FrameMasks() as fm:
        assert fm.add(img, mask, "clear_sky_fit") == FRAME_MASK_METHOD
        out = segment(img.copy(), FRAME_MASK_METHOD, valid_mask=valid)  # a copy of the frame is recognised
        assert np.array_equal(out, mask & valid)
    with pytest.raises(InputError, match="not segmented by the pipeline"):
        segment(img, FRAME_MASK_METHOD)  # forgotten after the run
    with FrameMasks() as fm, pytest.raises(InputError, match="mask: shape"):
        fm.add(img, mask[:5], "clear_sky_fit")


def test_combine_adds_the_common_part_in_quadrature_and_widens_the_interval():
    rec = {"estimate": 1000.0, "sigma": 30.0, "ci95": [950.0, 1070.0], "sigma_source": "bootstrap",
           "diagnostics": {}}
    hu.combine(rec, 40.0, "calibration")
    assert rec["sigma"] == pytest.approx(50.0)
    assert rec["ci95"][0] == pytest.approx(1000.0 - math.hypot(50.0, Z95 * 40.0))
    assert rec["ci95"][1] == pytest.approx(1000.0 + math.hypot(70.0, Z95 * 40.0))
    assert rec["sigma_source"] == "bootstrap+calibration"
    assert rec["diagnostics"]["sigma_estimator"] == 30.0 and rec["diagnostics"]["sigma_calibration"] == 40.0
    # no own sigma: the interval is the normal one of the common part
    rec = {"estimate": 10.0, "sigma": None, "diagnostics": {}}
    hu.combine(rec, 2.0, "calibration")
    assert rec["sigma"] == pytest.approx(2.0) and rec["ci95"] == pytest.approx([10 - Z95 * 2, 10 + Z95 * 2])


def test_combine_takes_asymmetric_common_half_widths():
    rec = {"estimate": 1000.0, "sigma": 30.0, "ci95": [950.0, 1070.0], "diagnostics": {}}
    hu.combine(rec, 40.0, "calibration", common_half95=(60.0, 120.0))
    assert rec["ci95"][0] == pytest.approx(1000.0 - math.hypot(50.0, 60.0))
    assert rec["ci95"][1] == pytest.approx(1000.0 + math.hypot(70.0, 120.0))


def test_stereo_common_uncertainty_is_skewed_upwards_for_a_far_high_cloud():
    """3000 m base at 60 deg zenith, 500 m baseline, 0.2 deg tilt and heading sigma: h ~ B / parallax, longer upper tail."""
    from allsky_core.camera import Camera

    def cal():
        cam = Camera.from_dict({"lens": {"projection": "equidistant", "width": 128, "height": 128, "fov_deg": 180.0,
                                         "f_px": 128 / math.pi, "cx": 63.5, "cy": 63.5}})

        class Cal:
            camera = cam
            parameter_names = ["cx_px", "cy_px", "f_px", "heading_deg", "tilt_east_deg", "tilt_north_deg"]
            covariance = np.diag([0.04, 0.04, 0.01, 0.04, 0.04, 0.04])
        return Cal()

    a, b = cal(), cal()
    h = 3000.0
    target = np.array([h * math.tan(math.radians(60.0)), 0.0, h])
    px, _ = a.camera.project((target / np.linalg.norm(target))[None])
    first = hu.stereo_common_uncertainty(a, b, (0, 0, 0), (500.0, 0, 0), px, h, 0.3, propagation="first_order")
    auto = hu.stereo_common_uncertainty(a, b, (0, 0, 0), (500.0, 0, 0), px, h, 0.3, propagation="auto")
    assert first["propagation"] == "first_order" and first["half95_m"] is None
    assert first["sigma_m"] / h > 0.10  # in the regime where first order is not trusted
    assert auto["propagation"] == "sampled"
    below, above = auto["half95_m"]
    assert above > 1.2 * below  # the interval reaches further up than down
    assert hu.stereo_common_sigma_m(a, b, (0, 0, 0), (500.0, 0, 0), px, h, 0.3)[0] == pytest.approx(first["sigma_m"])


def test_position_sigma_grows_with_range_and_heading_error():
    from allsky_core.camera import Camera

    cam = Camera.from_dict({"lens": {"projection": "equidistant", "width": 64, "height": 64, "fov_deg": 180.0,
                                     "f_px": 20.0, "cx": 31.5, "cy": 31.5}})

    class Cal:  # a calibration with a covariance in the uncertainty chain's names
        camera = cam
        parameter_names = ["cx_px", "cy_px", "f_px", "heading_deg", "tilt_east_deg", "tilt_north_deg"]
        covariance = np.diag([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])

    r1, c1 = hu.position_sigmas_m(Cal(), 500.0, 1000.0, 10.0)
    r2, c2 = hu.position_sigmas_m(Cal(), 1000.0, 1000.0, 10.0)
    assert r1 == pytest.approx(500.0 * 10.0 / 1000.0)  # no angular error: the base error scales the range
    assert c1 == pytest.approx(500.0 * math.radians(1.0)) and c2 == pytest.approx(2 * c1)
    assert r2 > r1


def test_every_value_has_a_sigma_and_interval_and_all_segmentations_are_scored(tiny_render):
    doc = estimate_scene(load_observation(tiny_render))
    ok = [r for r in doc["records"] if r["status"] == "ok"]
    assert ok
    geo = [r for r in ok if r["estimator"] in ("cloud_base", "cloud_location", "cloud_width")]
    for r in ok:
        if r["estimator"] == "calibration" and r["quantity"] == "tilt_deg":
            continue  # a calibration that holds the tilt fixed reports no tilt sigma
        assert r["sigma"] is not None and r["sigma"] > 0, r
        lo, hi = r["ci95"]
        assert lo <= r["estimate"] <= hi, r
    for r in geo:
        assert "calibration" in r["sigma_source"], r
    methods = {r["method"] for r in ok if r["estimator"] == "cloudiness"}
    assert {"clear_sky_colour", "clear_sky_fit", "hyta", "rbr", "hsv_thesis"} <= methods
    assert doc["options"]["segmentation"] == "clear_sky_colour"


def test_unknown_segmentation_is_rejected():
    with pytest.raises(InputError, match="segmentation: unknown"):
        EstimateOptions(segmentation="otsu")
    with pytest.raises(InputError, match="segmentation: unknown"):
        EstimateOptions(compare_segmentations=("hyta", "nope"))
    with pytest.raises(InputError, match="sun_exclusion_deg"):
        EstimateOptions(sun_exclusion_deg=-1.0)


def test_compass_gate_rejects_a_sun_heading_that_contradicts_the_compass():
    import dataclasses

    from allsky_core.calibration import Calibration
    from allsky_core.calibration.model import mount_from_angles
    from allsky_core.camera import Camera
    from allsky_core.pipeline.calibrate import COMPASS_GATE_MIN_DEG, compass_gate

    lens = Camera.from_dict({"lens": {"projection": "equidistant", "width": 64, "height": 64, "fov_deg": 180.0,
                                      "f_px": 20.0, "cx": 31.5, "cy": 31.5}}).lens
    names = ("cx_px", "cy_px", "f_px", "heading_deg", "tilt_east_deg", "tilt_north_deg")

    def cal(heading, source="sun"):
        m = mount_from_angles(heading, 0.3, -0.2)
        return Calibration(Camera(lens, m), "auto", names, np.array([31.5, 31.5, 20.0, heading, 0.3, -0.2]),
                           np.diag([0.01, 0.01, 0.01, 0.25, 0.04, 0.04]), diagnostics={"heading_source": source})

    assert compass_gate(cal(3.0)) is None  # a mounting error within the gate is the sun's to measure
    assert compass_gate(cal(357.0)) is None  # wrapped
    assert compass_gate(cal(128.0, source="compass (sun hidden)")) is None
    g = compass_gate(cal(128.0))
    assert g is not None and g.camera.mount.heading_deg == pytest.approx(0.0, abs=1e-9)
    assert g.camera.mount.tilt_deg == pytest.approx(0.0, abs=1e-9)
    assert g.sigma("heading_deg") == pytest.approx(1.0) and g.sigma("tilt_east_deg") == pytest.approx(1.0)
    assert g.sigma("cx_px") == pytest.approx(0.1)  # lens part kept
    assert "rejected" in g.diagnostics["heading_source"]
    assert compass_gate(cal(COMPASS_GATE_MIN_DEG + 1.0)) is not None


def test_thesis_preset_values_have_a_sigma_too(tiny_render):
    doc = estimate_scene(load_observation(tiny_render), EstimateOptions(method="thesis"))
    ok = [r for r in doc["records"] if r["status"] == "ok"]
    assert any(r["estimator"] == "calibration" for r in ok)
    for r in ok:
        assert r["sigma"] is not None and r["sigma"] > 0 and r["ci95"] is not None, r


def test_circle_fit_sigmas_shrink_with_more_points():
    from allsky_core.pipeline.calibrate import circle_fit_sigmas

    rng = np.random.default_rng(1)

    def pts(n):
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        r = 100.0 + rng.normal(0.0, 2.0, n)
        return np.c_[50 + r * np.cos(a), 60 + r * np.sin(a)]

    c1, r1 = circle_fit_sigmas(pts(20), 50.0, 60.0, 100.0)
    c2, r2 = circle_fit_sigmas(pts(2000), 50.0, 60.0, 100.0)
    assert r2 == pytest.approx(2.0 / math.sqrt(2000), rel=0.1) and c2 == pytest.approx(2.0 * math.sqrt(2 / 2000), rel=0.1)
    assert c1 > c2 and r1 > r2
    assert circle_fit_sigmas(pts(3), 50.0, 60.0, 100.0) == (None, None)
