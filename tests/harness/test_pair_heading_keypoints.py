"""The pipeline's pair-heading step with the keypoint fit: two sun headings (+-3.8 deg) joined with the
relative heading from a textured layer (analytic render, no Mitsuba), their covariance carried on."""

import math
import sys
from pathlib import Path

import numpy as np
import pymap3d
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "geometry"))

import geometry_skysim as sky

from allsky_core.calibration.result import Calibration
from allsky_core.pipeline import calibrate as E
from allsky_core.pipeline import uncertainty as hu
from allsky_core.pipeline.context import Context, EstimateOptions
from allsky_core.pipeline.observation import (
    FrameObservation,
    SceneObservation,
    StationObservation,
)

SITE = (1.34, 103.68, 20.0)
B_ENU = (-2.3, 101.4, 0.0)
UTC = "2015-10-29T04:58:01Z"
HEADING_A, HEADING_B = 169.0, 196.0
SUN_ERR_A, SUN_ERR_B = 2.0, -3.0  # the sun headings' errors [deg]
SUN_SIGMA = 3.8


def station(name, enu, image):
    lat, lon, alt = pymap3d.enu2geodetic(*enu, *SITE)
    spec = {"projection": "equisolid", "fov_deg": 180.0, "width": 256, "height": 256}
    return StationObservation(name, float(lat), float(lon), float(alt), spec, None,
                              (FrameObservation(0, UTC, "frame_000.png", image),))


def sun_calibration(cam, heading):
    lens = cam.lens
    names = ("cx", "cy", "f_px", "heading_deg", "tilt_east_deg", "tilt_north_deg")
    c = sky.camera("equisolid", 256, heading_deg=heading)
    return Calibration(c, "auto", names, np.array([lens.cx, lens.cy, lens.f_px, heading, 0.0, 0.0]),
                       np.diag([0.01, 0.01, 0.01, SUN_SIGMA**2, 0.01, 0.01]), diagnostics={"heading_source": "sun"})


@pytest.fixture(scope="module")
def ctx():
    field = sky.plane_field(cover=0.6, seed=4, blob_m=300.0)
    cam_a = sky.camera("equisolid", 256, heading_deg=HEADING_A)
    cam_b = sky.camera("equisolid", 256, heading_deg=HEADING_B)
    img_a = sky.render_plane(cam_a, [0.0, 0.0, 0.0], 1200.0, field)
    img_b = sky.render_plane(cam_b, B_ENU, 1200.0, field)
    obs = SceneObservation("layer", (station("A", (0.0, 0.0, 0.0), img_a), station("B", B_ENU, img_b)))
    c = Context(obs=obs, options=EstimateOptions(segmentation="hyta", pair_heading=True),
                positions_enu_m=obs.positions_enu_m())
    c.calibrations = {"A": sun_calibration(cam_a, HEADING_A + SUN_ERR_A),
                      "B": sun_calibration(cam_b, HEADING_B + SUN_ERR_B)}
    for name in ("A", "B"):
        c.records.extend(E._calibration_records(obs.station(name), c.calibrations[name], "auto"))
    E.run_pair_heading(c)
    return c


def test_pair_heading_takes_the_difference_from_keypoints(ctx):
    ha = ctx.calibrations["A"].camera.mount.heading_deg
    hb = ctx.calibrations["B"].camera.mount.heading_deg
    rel = (hb - ha + 180.0) % 360.0 - 180.0
    assert rel == pytest.approx(HEADING_B - HEADING_A, abs=0.15)
    # the common error stays the suns' mean: (2 - 3) / 2
    assert 0.5 * (ha + hb) - 0.5 * (HEADING_A + HEADING_B) == pytest.approx(0.5 * (SUN_ERR_A + SUN_ERR_B), abs=0.1)
    rec = [r for r in ctx.records if r["estimator"] == "calibration" and r["station"] == "B"
           and r["quantity"] == "heading_deg" and r["status"] == "ok" and r["method"] == "auto"]
    assert rec, [(r["method"], r["status"], r.get("reason")) for r in ctx.records]
    d = rec[0]["diagnostics"]
    assert d["relative_fit"] == "keypoints" and d["keypoint_fit_failure"] is None
    assert d["dof"] == 3 and d["relative_tilt_applied"]
    tilt = ctx.calibrations["B"].camera.mount.tilt_deg
    assert tilt < 0.2  # the layer was rendered level: no relative tilt to apply
    assert d["sigma_relative_deg"] < 0.3


def test_pair_heading_covariance_reaches_the_propagation(ctx):
    ca, cb = ctx.calibrations["A"], ctx.calibrations["B"]
    c = hu.heading_cross_covariance_deg2(ca, "B")
    assert c == pytest.approx(hu.heading_cross_covariance_deg2(cb, "A"))
    sa, sb = ca.sigma("heading_deg"), cb.sigma("heading_deg")
    assert sa > 2.0 and sb > 2.0
    rel_sigma = math.sqrt(sa**2 + sb**2 - 2 * c)
    d = [r for r in ctx.records if r["station"] == "B" and r["quantity"] == "heading_deg" and r["method"] == "auto"]
    assert rel_sigma == pytest.approx(d[0]["diagnostics"]["sigma_relative_deg"], rel=0.05)


def test_pair_tilts_share_the_partners_tilt_covariance(ctx):
    from allsky_core.pipeline.uncertainty import calibration_cross_covariance
    from allsky_core.uncertainty.chain import calibration_covariance

    c = calibration_cross_covariance(ctx.calibrations["B"], "A")
    ca = calibration_covariance(ctx.calibrations["A"])
    cb = calibration_covariance(ctx.calibrations["B"])
    np.testing.assert_allclose(c[4:6, 4:6], ca[4:6, 4:6], atol=1e-12)
    # B's tilt: A's plus the relative tilt's own variance
    assert np.all(np.diag(cb)[4:6] > np.diag(ca)[4:6])


def test_pair_cross_covariance_is_a_valid_joint_covariance(ctx):
    from allsky_core.pipeline.uncertainty import calibration_cross_covariance
    from allsky_core.uncertainty.chain import calibration_covariance

    ca, cb = ctx.calibrations["A"], ctx.calibrations["B"]
    c = calibration_cross_covariance(ca, "B")
    full = np.block([[calibration_covariance(ca), c], [c.T, calibration_covariance(cb)]])
    assert np.linalg.eigvalsh(0.5 * (full + full.T)).min() > -1e-9
    u = hu.stereo_common_uncertainty(ca, cb, (0.0, 0.0, 0.0), B_ENU, np.array([[128.0, 100.0], [150.0, 128.0]]),
                                     1200.0, 0.5, propagation="first_order", cov_cal_ab=c)
    assert u is not None and u["heading_cov_ab_deg2"] == pytest.approx(c[3, 3])
