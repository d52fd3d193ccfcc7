"""The pipeline's partner-heading step: a station whose heading fell back on the compass takes it
from a partner station with a sun heading (analytic box clouds, no Mitsuba)."""

import math
import sys
from pathlib import Path

import numpy as np
import pymap3d
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "calibration"))

import geometry_skysim as sky  # noqa: E402
from test_calibration_partner import B_ENU, SITE, TRUE_HEADING_B, boxes, compass_calibration  # noqa: E402

import dataclasses  # noqa: E402

from allsky_core.errors import InputError  # noqa: E402
from allsky_core.pipeline import calibrate as E  # noqa: E402
from allsky_core.pipeline.context import Context, EstimateOptions  # noqa: E402
from allsky_core.pipeline.observation import FrameObservation, SceneObservation, StationObservation  # noqa: E402

UTC = "2026-06-21T11:00:00Z"


def station(name, enu, image):
    lat, lon, alt = pymap3d.enu2geodetic(*enu, *SITE)
    spec = {"projection": "equidistant", "fov_deg": 180.0, "width": 256, "height": 256}
    return StationObservation(name, float(lat), float(lon), float(alt), spec, None,
                              (FrameObservation(0, UTC, "frame_000.png", image),))


def sun_calibration(cam):
    cal = compass_calibration(cam, sigma_deg=0.1)
    return dataclasses.replace(cal, diagnostics={"heading_source": "sun"})


@pytest.fixture(scope="module")
def scene():
    cam_a = sky.camera("equidistant", 256)
    bx = boxes()
    img_a = sky.render_boxes(cam_a, [0, 0, 0], bx, ss=2)
    img_b = sky.render_boxes(sky.camera("equidistant", 256, heading_deg=TRUE_HEADING_B), B_ENU, bx, ss=2)
    obs = SceneObservation("boxes", (station("A", (0.0, 0.0, 0.0), img_a), station("B", tuple(B_ENU), img_b)))
    return obs, cam_a


def context(obs, cam_a, b_source="compass (sun not used: hidden)", a_source="sun", compass_sigma_deg=1.0):
    ctx = Context(obs=obs, options=EstimateOptions(segmentation="hyta"), positions_enu_m=obs.positions_enu_m())
    cal_a = dataclasses.replace(sun_calibration(cam_a), diagnostics={"heading_source": a_source})
    cal_b = dataclasses.replace(compass_calibration(sky.camera("equidistant", 256), sigma_deg=compass_sigma_deg),
                                  diagnostics={"heading_source": b_source})
    ctx.calibrations = {"A": cal_a, "B": cal_b}
    for name, cal, method in (("A", cal_a, "auto"), ("B", cal_b, "auto+compass")):
        ctx.records.extend(E._calibration_records(obs.station(name), cal, method))
    return ctx


def test_a_compass_station_takes_its_heading_from_the_sun_station(scene):
    obs, cam_a = scene
    ctx = context(obs, cam_a)
    n_a = sum(r["station"] == "A" for r in ctx.records)
    E.run_partner_heading(ctx)
    cal_b = ctx.calibrations["B"]
    assert abs(cal_b.camera.mount.heading_deg - TRUE_HEADING_B) < 0.15
    assert cal_b.diagnostics["heading_source"].startswith("partner A")
    methods = {r["method"] for r in ctx.records if r["station"] == "B"}
    assert methods == {"auto+partner", "auto+compass_replaced"}
    head = {r["method"]: r for r in ctx.records if r["station"] == "B" and r["quantity"] == "heading_deg"}
    assert head["auto+compass_replaced"]["estimate"] == pytest.approx(0.0)
    assert head["auto+partner"]["estimate"] == pytest.approx(cal_b.camera.mount.heading_deg)
    assert head["auto+partner"]["sigma"] >= 0.1  # A's heading sigma passes on
    assert head["auto+partner"]["diagnostics"]["partner"] == "A"
    assert sum(r["station"] == "A" for r in ctx.records) == n_a  # the partner is untouched


def test_without_a_sun_station_the_compass_stays_and_says_why(scene):
    obs, cam_a = scene
    ctx = context(obs, cam_a, a_source="compass (sun not used: hidden)")
    E.run_partner_heading(ctx)
    assert ctx.calibrations["B"].camera.mount.heading_deg == pytest.approx(0.0)
    failed = [r for r in ctx.records if r["method"] == "auto+partner"]
    assert {r["station"] for r in failed} == {"A", "B"}
    assert all(r["status"] == "failed" and "no station with a sun heading" in r["reason"] for r in failed)
    assert any(r["method"] == "auto+compass" and r["station"] == "B" for r in ctx.records)


def test_the_other_presets_keep_the_compass(scene):
    obs, cam_a = scene
    ctx = context(obs, cam_a)
    ctx.options = EstimateOptions(method="level")
    before = list(ctx.records)
    E.run_partner_heading(ctx)
    assert ctx.records == before
    assert np.isclose(ctx.calibrations["B"].camera.mount.heading_deg, 0.0)


def test_a_partner_heading_less_precise_than_the_compass_is_recorded_but_not_used(scene):
    obs, cam_a = scene
    ctx = context(obs, cam_a, compass_sigma_deg=0.05)  # a compass better than the partner's 0.1 deg heading
    before = [r for r in ctx.records if r["station"] == "B"]
    E.run_partner_heading(ctx)
    assert ctx.calibrations["B"].camera.mount.heading_deg == pytest.approx(0.0)
    after = [r for r in ctx.records if r["station"] == "B"]
    assert after[: len(before)] == before  # the compass calibration's records stay
    (unused,) = after[len(before):]
    assert unused["method"] == "auto+partner_unused" and unused["status"] == "ok"
    assert abs(unused["estimate"] - TRUE_HEADING_B) < 0.15
    assert "not below the compass's 0.05 deg" in unused["diagnostics"]["reason"]


def test_the_partner_heading_can_be_switched_off(scene):
    obs, cam_a = scene
    ctx = context(obs, cam_a)
    ctx.options = EstimateOptions(segmentation="hyta", partner_heading=False)
    before = list(ctx.records)
    E.run_partner_heading(ctx)
    assert ctx.records == before
    with pytest.raises(InputError, match="partner_heading: expected true or false"):
        EstimateOptions(partner_heading="yes")


def test_partner_heading_is_a_study_factor():
    from synth.harness.factors import FACTORS
    from synth.harness.study import expand_cases, parse_study

    spec = parse_study({"name": "ph", "scene": "test_pair", "factors": {"partner_heading": [True, False]}})
    cases = expand_cases(spec)
    assert FACTORS["partner_heading"].target == "estimate"
    assert [c.estimate["partner_heading"] for c in cases] == [True, False]
    assert cases[0].case_id.startswith("phTrue") and cases[1].case_id.startswith("phFalse")


def test_joint_pair_headings_takes_the_difference_from_the_partner_fit():
    """Two sun headings (+-2 deg) and a relative heading (+-0.1 deg): the pair keeps the suns' mean
    rotation and the partner fit's difference (least squares by hand)."""
    from allsky_core.pipeline.calibrate import joint_pair_headings

    x, y, cov = joint_pair_headings(10.0, 2.0, 25.0, 2.0, 14.0, 0.1)
    # Misclosure 1 deg shared equally by the two equal-weight suns: x = 10.5, y = 24.5 (to the 0.1 deg weight).
    assert x == pytest.approx(10.5, abs=0.01) and y - x == pytest.approx(14.0, abs=0.01)
    assert math.sqrt(cov[0, 0] + cov[1, 1] - 2 * cov[0, 1]) == pytest.approx(0.1, rel=0.01)
    assert math.sqrt(cov[0, 0]) == pytest.approx(math.sqrt(2.0), rel=0.01)  # the two suns averaged
    # Wrapped headings: 359 and 1 deg with a relative heading of +2 deg agree exactly.
    x, y, _ = joint_pair_headings(359.0, 1.0, 1.0, 1.0, 2.0, 0.1)
    assert x == pytest.approx(359.0, abs=1e-9) and y == pytest.approx(361.0, abs=1e-9)
