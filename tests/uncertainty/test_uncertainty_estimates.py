"""Cloud-level uncertainty (random part averages, calibration part does not), estimates.json records,
and the calibration's covariance flowing into the chain."""

import math

import numpy as np
import pytest

from allsky_core import Camera, Lens
from allsky_core.camera import enu_from_zenith_azimuth, zenith_azimuth_from_enu
from allsky_core.errors import InputError
from allsky_core.uncertainty import Uncertain
from allsky_core.uncertainty import chain as ch
from allsky_core.uncertainty import estimates as es


@pytest.fixture(scope="module")
def cam():
    return Camera(Lens.from_fov("equidistant", 190.0, 250.0, 512, 512))


def test_cloud_mean_monte_carlo(cam):
    """20 features of one cloud; mount errors common to all, pixel noise independent; mean aggregate."""
    rng = np.random.default_rng(4)
    rig = ch.StereoRig(cam, cam, (0, 0, 0), (1000.0, 0, 0))
    m = 20
    P = np.c_[rng.uniform(200, 800, m), rng.uniform(-300, 300, m), np.full(m, 1500.0)]
    pa, pb, _ = rig.project(P)
    cm = ch.mount_covariance(1.0, 0.5)
    pred = es.stereo_cloud_uncertain(cam, cam, (0, 0, 0), (1000.0, 0, 0), pa, pb, pixel_sigma_px=0.5,
                                     cov_cal_a=cm, cov_cal_b=cm, aggregate="mean")
    assert pred["sigma_common_m"][2] > 5 * pred["sigma_random_m"][2]  # the common part dominates
    est = []
    for _ in range(600):
        obs = []
        for c, pos in ((rig.camera_a, rig.position_a_enu_m), (rig.camera_b, rig.position_b_enu_m)):
            q = ch.camera_params(c).copy()
            q[3] += rng.normal(0, 1.0)
            q[4:6] += rng.normal(0, 0.5, 2)
            pix, _ = ch.project_rows(c, P - np.asarray(pos), np.tile(q, (m, 1)))
            obs.append(pix + rng.normal(0, 0.5, pix.shape))
        x = rig.nominal_inputs(obs[0], obs[1])
        est.append(ch.stereo_points(rig, x).mean(axis=0))
    est = np.array(est)
    assert est[:, 2].std(ddof=1) == pytest.approx(pred["cloud_base_altitude_m"].sigma, rel=0.12)
    assert est[:, 0].std(ddof=1) == pytest.approx(pred["east_m"].sigma, rel=0.12)


def test_estimate_record(cam):
    u = Uncertain(1520.0, 30.0, unit="m")
    rec = es.estimate_record("cloud_base", "stereo_sparse", "cloud_base_altitude_m", "A+B", "A:1", (10.0, 20.0), u)
    assert rec["estimate"] == 1520.0 and rec["sigma"] == 30.0
    assert rec["ci95"] == pytest.approx([1520 - 58.799, 1520 + 58.799], abs=1e-3)
    assert rec["pixel"] == [10.0, 20.0] and rec["diagnostics"]["ci95_method"] == "gaussian"
    with pytest.raises(InputError, match="Uncertain"):
        es.estimate_record("a", "b", "c", "d", "e", None, 3.0)
    with pytest.raises(InputError, match="aggregate"):
        es.stereo_cloud_uncertain(cam, cam, (0, 0, 0), (1000, 0, 0), [[256, 256]], [[200, 256]],
                                  pixel_sigma_px=0.5, aggregate="mode")


def test_calibration_fit_covariance_into_chain(cam):
    """fit_camera's covariance -> chain.calibration_covariance -> zenith σ equals the calibration's own map."""
    from allsky_core.calibration.maps import zenith_sigma_map
    from allsky_core.calibration.model import fit_camera
    from allsky_core.calibration.result import Calibration

    rng = np.random.default_rng(7)
    true = ch.camera_with_params(cam, [257.0, 254.0, cam.lens.f_px * 1.01, 20.0, 0.4, -0.3])
    zen = np.radians(rng.uniform(5, 85, 60))
    az = np.radians(rng.uniform(0, 360, 60))
    d = enu_from_zenith_azimuth(zen, az)
    pix = true.project(d)[0] + rng.normal(0, 0.3, (60, 2))
    fit = fit_camera(d, pix, "equidistant", 512, 512, 190.0, initial=cam.__class__(cam.lens, true.mount))
    cal = Calibration(fit.camera, "test", fit.parameter_names, fit.parameters, fit.covariance)
    cov6 = ch.calibration_covariance(cal)
    assert cov6[0, 0] == pytest.approx(fit.covariance[0, 0]) and cov6[3, 3] > 0
    p = np.array([[300.0, 180.0]])
    x = np.hstack([p, ch.camera_params(cal)[None]])

    def zenith(xx):
        return zenith_azimuth_from_enu(ch.directions_of_pixels(cal, xx[:, :2], xx[:, 2:]))[0][:, None]

    j = ch.jacobian_rows(zenith, x, np.array([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-4, 1e-4, 1e-4]))[0]
    sig_chain = math.sqrt(float(j[0, 2:] @ cov6 @ j[0, 2:]))
    sig_map = zenith_sigma_map(cal, step_px=1)[180, 300]
    assert sig_chain == pytest.approx(sig_map, rel=0.02)


def test_cloud_from_points_equals_from_pixels(cam):
    rig = ch.StereoRig(cam, cam, (0, 0, 0), (1000.0, 0, 0))
    P = np.array([[300.0, 100.0, 1500.0], [500.0, -200.0, 1520.0], [650.0, 50.0, 1490.0], [np.nan, 0, 0]])
    pa, pb, _ = rig.project(P[:3])
    cm = ch.mount_covariance(1.0, 0.5)
    a = es.stereo_cloud_uncertain(cam, cam, (0, 0, 0), (1000.0, 0, 0), pa, pb, pixel_sigma_px=0.5,
                                  cov_cal_a=cm, cov_cal_b=cm, station_altitude_m=10.0)
    b = es.stereo_cloud_uncertain_from_points(P, cam, cam, (0, 0, 0), (1000.0, 0, 0), pixel_sigma_px=0.5,
                                              cov_cal_a=cm, cov_cal_b=cm, station_altitude_m=10.0)
    assert b["n_points"] == 3
    assert b["cloud_base_altitude_m"].value == pytest.approx(1510.0)
    assert b["cloud_base_altitude_m"].sigma == pytest.approx(a["cloud_base_altitude_m"].sigma, rel=1e-9)
    assert not es.stereo_cloud_uncertain(cam, cam, (0, 0, 0), (1000.0, 0, 0), pa, pb,
                                         pixel_sigma_px=0.5)["calibration_included"]


def _cloud_trials(rig, P, n, rng, pixel=0.5, heading=1.0, tilt=0.5, aggregate=np.median):
    est = []
    m = P.shape[0]
    for _ in range(n):
        obs = []
        for c, pos in ((rig.camera_a, rig.position_a_enu_m), (rig.camera_b, rig.position_b_enu_m)):
            q = ch.camera_params(c).copy()
            q[3] += rng.normal(0, heading)
            q[4:6] += rng.normal(0, tilt, 2)
            pix, _ = ch.project_rows(c, P - np.asarray(pos), np.tile(q, (m, 1)))
            obs.append(pix + rng.normal(0, pixel, pix.shape))
        pts = ch.stereo_points(rig, rig.nominal_inputs(obs[0], obs[1]), front_only=True)
        est.append(aggregate(pts[np.all(np.isfinite(pts), axis=1)], axis=0))
    return np.array(est)


def test_cloud_sampled_matches_first_order_where_linear(cam):
    rng = np.random.default_rng(5)
    rig = ch.StereoRig(cam, cam, (0, 0, 0), (1000.0, 0, 0))
    P = np.c_[rng.uniform(200, 800, 12), rng.uniform(-300, 300, 12), np.full(12, 1500.0)]
    pa, pb, _ = rig.project(P)
    cm = ch.mount_covariance(1.0, 0.5)
    kw = dict(pixel_sigma_px=0.5, cov_cal_a=cm, cov_cal_b=cm, station_altitude_m=100.0)
    fo = es.stereo_cloud_uncertain(cam, cam, (0, 0, 0), (1000.0, 0, 0), pa, pb, **kw)
    sa = es.stereo_cloud_uncertain(cam, cam, (0, 0, 0), (1000.0, 0, 0), pa, pb, propagation="sampled", rng=1, **kw)
    au = es.stereo_cloud_uncertain(cam, cam, (0, 0, 0), (1000.0, 0, 0), pa, pb, propagation="auto", **kw)
    assert fo["propagation"] == "first_order" and au["propagation"] == "first_order" and sa["propagation"] == "sampled"
    b = sa["cloud_base_altitude_m"]
    assert b.sigma == pytest.approx(fo["cloud_base_altitude_m"].sigma, rel=0.12)
    assert b.ci95.method == "percentile" and b.ci95.lo < b.value < b.ci95.hi
    assert b.ci95.lo == pytest.approx(b.value - 1.96 * b.sigma, rel=0.03)  # altitude includes the 100 m station
    with pytest.raises(InputError, match="propagation"):
        es.stereo_cloud_uncertain(cam, cam, (0, 0, 0), (1000.0, 0, 0), pa, pb, pixel_sigma_px=0.5, propagation="x")


def test_cloud_sampled_in_the_far_corner():
    """15 features at 3000 m, 60° zenith, baseline 500 m, 180° lens at 256 px: the common calibration part is
    strongly non-linear; the sampled robust σ follows the Monte Carlo, the interval is skewed upwards."""
    cam = Camera(Lens.from_fov("equidistant", 180.0, 127.0, 256, 256))
    rig = ch.StereoRig(cam, cam, (0, 0, 0), (500.0, 0, 0))
    rng = np.random.default_rng(6)
    c = np.array([250.0 + 2598.0, 4500.0, 3000.0])
    P = c + np.c_[rng.uniform(-200, 200, 15), rng.uniform(-200, 200, 15), np.zeros(15)]
    pa, pb, _ = rig.project(P)
    cm = ch.mount_covariance(1.0, 0.5)
    sa = es.stereo_cloud_uncertain(cam, cam, (0, 0, 0), (500.0, 0, 0), pa, pb, pixel_sigma_px=0.5, cov_cal_a=cm,
                                   cov_cal_b=cm, propagation="auto", n_samples=2000, rng=2)
    assert sa["propagation"] == "sampled"
    from allsky_core.uncertainty.nonlinear import robust_sigma

    est = _cloud_trials(rig, P, 800, rng)
    b = sa["cloud_base_altitude_m"]
    assert b.sigma == pytest.approx(float(robust_sigma(est[:, 2])), rel=0.12)
    assert b.ci95.hi - b.value > 1.5 * (b.value - b.ci95.lo)


def test_cloud_gps_covariance_adds_to_the_common_part(cam):
    rig = ch.StereoRig(cam, cam, (0, 0, 0), (1000.0, 0, 0))
    P = np.array([[500.0, 0.0, 2000.0], [520.0, 30.0, 2000.0]])
    pa, pb, _ = rig.project(P)
    g = ch.gps_covariance(3.0, 0.0)
    out = es.stereo_cloud_uncertain(cam, cam, (0, 0, 0), (1000.0, 0, 0), pa, pb, pixel_sigma_px=0.0,
                                    cov_position_a=np.zeros((3, 3)), cov_position_b=g)
    # Baseline error only: σh = h / B σ (zenith of the midpoint, to first order for both features).
    assert out["sigma_common_m"][2] == pytest.approx(2000.0 / 1000.0 * 3.0, rel=0.02)


def test_cloud_from_points_passes_the_propagation_on():
    cam = Camera(Lens.from_fov("equidistant", 180.0, 127.0, 256, 256))
    c = np.array([250.0 + 2598.0, 4500.0, 3000.0])
    P = c + np.c_[np.linspace(-150, 150, 6), np.linspace(100, -100, 6), np.zeros(6)]
    cm = ch.mount_covariance(1.0, 0.5)
    u = es.stereo_cloud_uncertain_from_points(P, cam, cam, (0, 0, 0), (500.0, 0, 0), pixel_sigma_px=0.5,
                                              cov_cal_a=cm, cov_cal_b=cm, propagation="auto", n_samples=200, rng=1)
    assert u["propagation"] == "sampled" and u["cloud_base_altitude_m"].ci95.method == "percentile"
