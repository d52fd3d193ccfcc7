"""Estimator chains: exact reconstruction, Jacobians against hand-derived derivatives, Monte Carlo on analytic cases."""

import math

import numpy as np
import pytest

from allsky_core import Camera, Lens
from allsky_core.errors import BelowHorizonError, DegenerateGeometryError, InputError
from allsky_core.uncertainty import chain as ch

F_PX = 250.0 / math.radians(95.0)


@pytest.fixture(scope="module")
def cam():
    return Camera(Lens.from_fov("equidistant", 190.0, 250.0, 512, 512))


@pytest.fixture(scope="module")
def rig(cam):
    return ch.StereoRig(cam, cam, (0.0, 0.0, 0.0), (1000.0, 0.0, 0.0))


def test_camera_params_round_trip(cam):
    p = np.array([250.0, 260.0, 160.0, 12.0, 0.3, -0.4])
    c = ch.camera_with_params(cam, p)
    np.testing.assert_allclose(ch.camera_params(c), p, atol=1e-12)
    assert c.mount.tilt_deg == pytest.approx(0.5)


def test_stereo_reconstructs_truth(rig):
    pts = np.array([[500.0, 300.0, 2000.0], [-800.0, 1500.0, 1200.0], [3000.0, -2000.0, 2500.0]])
    pa, pb, ok = rig.project(pts)
    assert ok.all()
    np.testing.assert_allclose(ch.stereo_points(rig, rig.nominal_inputs(pa, pb)), pts, atol=1e-6)


def test_stereo_jacobian_matches_epipolar_plane_formula(rig):
    """Point in the east-up plane, equidistant lens: z = b / (tan θA - tan θB), θ = (cx - u) / f (east = image left)."""
    b, x, z = 1000.0, 300.0, 1500.0
    pa, pb, _ = rig.project(np.array([[x, 0.0, z]]))
    r = ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=1.0, intervals=False)
    ta, tb = math.atan(x / z), math.atan((x - b) / z)
    d = math.tan(ta) - math.tan(tb)
    f = rig.camera_a.lens.f_px
    dz_dua = b / math.cos(ta) ** 2 / (f * d * d)
    dz_dub = -b / math.cos(tb) ** 2 / (f * d * d)
    jz = r.jacobian[0, 2]
    assert jz[0] == pytest.approx(dz_dua, rel=1e-5)
    assert jz[2] == pytest.approx(dz_dub, rel=1e-5)
    assert abs(jz[1]) < 1e-6 * abs(dz_dua) and abs(jz[3]) < 1e-6 * abs(dz_dua)  # out of the epipolar plane
    # Heading (rotation about the vertical) moves rays out of the epipolar plane: no first-order base change.
    assert abs(jz[4 + 3]) < 1e-6 * abs(dz_dua) and abs(jz[10 + 3]) < 1e-6 * abs(dz_dua)
    # Pixel-only σ of the base.
    assert r.sigma[0, 2] == pytest.approx(math.hypot(dz_dua, dz_dub), rel=1e-5)


def test_stereo_monte_carlo_pixel_noise(rig):
    p = np.array([[400.0, 800.0, 1800.0]])
    pa, pb, _ = rig.project(p)
    r = ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=0.3, intervals=False)
    rng = np.random.default_rng(5)
    n = 4000
    x = np.repeat(rig.nominal_inputs(pa, pb), n, axis=0)
    x[:, :4] += rng.normal(0, 0.3, (n, 4))
    est = ch.stereo_points(rig, x)
    emp = np.cov(est.T)
    np.testing.assert_allclose(np.sqrt(np.diag(emp)), r.sigma[0], rtol=0.06)
    # correlations too
    np.testing.assert_allclose(emp[0, 2] / math.sqrt(emp[0, 0] * emp[2, 2]),
                               r.covariance[0, 0, 2] / (r.sigma[0, 0] * r.sigma[0, 2]), atol=0.05)


def test_wind_chain_matches_analytic(cam):
    """Point at (x, 0, h), wind from the west (270°) at v: h = v dt / (tan θ2 - tan θ1); ∂h/∂v = h / v."""
    x, h, v, dt = 400.0, 1500.0, 10.0, 60.0
    p1 = cam.project(np.array([[x, 0.0, h]]))[0]
    p2 = cam.project(np.array([[x + v * dt, 0.0, h]]))[0]
    r = ch.wind_uncertainty(cam, p1, p2, v, 270.0, dt, pixel_sigma_px=0.5, wind_speed_sigma_mps=1.0,
                            wind_direction_sigma_deg=5.0, intervals=False)
    np.testing.assert_allclose(r.value[0], [x, 0.0, h], atol=1e-6)
    jh = r.jacobian[0, 2]
    assert jh[4] == pytest.approx(h / v, rel=1e-6)
    t1, t2 = math.atan(x / h), math.atan((x + v * dt) / h)
    d = math.tan(t2) - math.tan(t1)
    f = cam.lens.f_px
    assert jh[0] == pytest.approx(-v * dt / math.cos(t1) ** 2 / (f * d * d), rel=1e-5)
    assert jh[2] == pytest.approx(v * dt / math.cos(t2) ** 2 / (f * d * d), rel=1e-5)


def test_position_and_width_analytic(cam):
    h = 2000.0
    pix = cam.project(np.array([[600.0, -900.0, h], [1400.0, -900.0, h]]))[0]
    pos = ch.position_uncertainty(cam, pix, h, height_sigma_m=100.0, pixel_sigma_px=0.0)
    np.testing.assert_allclose(pos.value, [[600.0, -900.0], [1400.0, -900.0]], atol=1e-6)
    # only the height is uncertain: σE = |E| σh / h
    np.testing.assert_allclose(pos.sigma[:, 0], [600 * 0.05, 1400 * 0.05], rtol=1e-6)
    w = ch.width_uncertainty(cam, pix[:1], pix[1:], h, height_sigma_m=100.0, pixel_sigma_px=0.0)
    assert w.value[0, 0] == pytest.approx(800.0, abs=1e-6)
    assert w.sigma[0, 0] == pytest.approx(800.0 * 0.05, rel=1e-6)  # ∂w/∂h = w / h


def test_width_monte_carlo_with_pixels_and_height(cam):
    h = 1500.0
    pix = cam.project(np.array([[-300.0, 500.0, h], [500.0, 700.0, h]]))[0]
    r = ch.width_uncertainty(cam, pix[:1], pix[1:], h, height_sigma_m=60.0, pixel_sigma_px=0.7)
    rng = np.random.default_rng(2)
    n = 4000
    x = np.hstack([pix[:1], pix[1:], [[h]], ch.camera_params(cam)[None]]).repeat(n, axis=0)
    x[:, :4] += rng.normal(0, 0.7, (n, 4))
    x[:, 4] += rng.normal(0, 60.0, n)
    est = ch.width_at_altitude(cam, x)[:, 0]
    assert est.std() == pytest.approx(r.sigma[0, 0], rel=0.06)


def test_calibration_covariance_adapter(cam):
    names = ["cx", "cy", "f_px", "k1", "heading_deg", "tilt_east_deg", "tilt_north_deg"]
    m = np.diag([0.25, 0.36, 1.0, 1e-4, 0.04, 0.01, 0.01])
    m[0, 5] = m[5, 0] = 0.02
    out = ch.calibration_covariance({"names": names, "matrix": m})
    assert out[0, 0] == 0.25 and out[2, 2] == 1.0 and out[3, 3] == 0.04 and out[0, 4] == 0.02
    from allsky_core.calibration.result import Calibration

    m2 = m.copy()
    m2[3, :] = m2[:, 3] = np.nan  # k1 held fixed
    cal = Calibration(cam, "test", tuple(names), np.zeros(7), m2)
    np.testing.assert_allclose(ch.calibration_covariance(cal), out)
    rad = ch.calibration_covariance({"names": ["heading_rad"], "matrix": [[math.radians(2.0) ** 2]]})
    assert rad[3, 3] == pytest.approx(4.0)


def test_bad_input(cam, rig):
    with pytest.raises(BelowHorizonError, match="outside the image circle"):
        ch.directions_of_pixels(cam, [[0.0, 0.0]])
    with pytest.raises(InputError, match="height_m"):
        ch.points_at_altitude(cam, [[256.0, 256.0, -5.0, *ch.camera_params(cam)]])
    with pytest.raises(DegenerateGeometryError, match="zero baseline"):
        ch.StereoRig(cam, cam, (0, 0, 0), (0, 0, 0))
    with pytest.raises(InputError, match="pixel_sigma_px"):
        ch.stereo_uncertainty(rig, [[256, 256]], [[200, 256]], pixel_sigma_px=-0.5)
    with pytest.raises(InputError, match="heading_sigma_deg"):
        ch.mount_covariance(-1.0, 0.5)
    with pytest.raises(InputError, match="dt_s"):
        ch.wind_points(cam, np.zeros((1, 12)), 0.0)


def test_row_functions_equal_camera_methods(cam):
    """The grouped per-row unprojection/projection equal Camera.unproject/project with the same parameters."""
    rng = np.random.default_rng(3)
    q = np.tile(ch.camera_params(cam), (6, 1))
    q[:, :3] += rng.normal(0, 1.0, (6, 3))
    q[:, 3:] += rng.normal(0, 2.0, (6, 3))
    q[:3, :3] = q[0, :3]  # some rows share a lens
    pix = np.array([[256.0, 256.0], [300.0, 200.0], [100.0, 300.0], [400.0, 380.0], [250.0, 60.0], [200.0, 256.0]])
    d = ch.directions_of_pixels(cam, pix, q)
    pts = np.array([[100.0, 200.0, 1000.0], [-500.0, 30.0, 900.0], [0.0, 0.0, 1.0], [800.0, -600.0, 500.0],
                    [10.0, 10.0, 3000.0], [-2000.0, 100.0, 1500.0]])
    pp, ok = ch.project_rows(cam, pts, q)
    for i in range(6):
        c = ch.camera_with_params(cam, q[i])
        np.testing.assert_allclose(d[i], c.unproject(pix[i : i + 1])[0][0], atol=1e-13)
        np.testing.assert_allclose(pp[i], c.project(pts[i : i + 1])[0][0], atol=1e-9)
    assert ok.all()


def test_mount_rotations_equal_mount_rotation():
    from allsky_core import Mount

    rows = np.array([[0.0, 0.0, 0.0], [37.0, 0.0, 0.0], [-120.0, 3.0, -4.0], [400.0, 0.0, 10.0], [5.0, 1e-7, 0.0]])
    r = ch.mount_rotations(rows)
    for i, (h, te, tn) in enumerate(rows):
        t = math.hypot(te, tn)
        m = Mount(h, t, math.degrees(math.atan2(te, tn)) if t > 0 else 0.0)
        np.testing.assert_allclose(r[i], m.rotation, atol=1e-13)


def test_wind_chain_monte_carlo(cam):
    """Pixel noise and wind speed/direction errors through the geometry's heights_from_tracks."""
    P, disp = np.array([[400.0, 600.0, 1500.0]]), np.array([600.0, 0.0, 0.0])
    p1, p2 = cam.project(P)[0], cam.project(P + disp)[0]
    r = ch.wind_uncertainty(cam, p1, p2, 10.0, 270.0, 60.0, pixel_sigma_px=0.5, wind_speed_sigma_mps=1.0,
                            wind_direction_sigma_deg=5.0, intervals=False)
    rng = np.random.default_rng(8)
    n = 3000
    x = np.hstack([p1, p2, [[10.0, 270.0]], ch.camera_params(cam)[None]]).repeat(n, axis=0)
    x[:, :4] += rng.normal(0, 0.5, (n, 4))
    x[:, 4] += rng.normal(0, 1.0, n)
    x[:, 5] += rng.normal(0, 5.0, n)
    est = ch.wind_points(cam, x, 60.0)
    np.testing.assert_allclose(est.std(axis=0, ddof=1), r.sigma[0], rtol=0.08)
