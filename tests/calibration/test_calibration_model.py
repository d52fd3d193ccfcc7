"""Least-squares fisheye fit (generalised collinearity, seed 001) and projection choice by BIC.

Points of known direction are projected through a known allsky_core.Camera and
perturbed with Gaussian centroid noise; the goals of issue 3 are checked on them.
"""

import math

import numpy as np
import pytest

from allsky_core import Camera, Lens, Mount
from allsky_core.calibration import GridLayout, fit_camera, select_projection, sun_direction_enu
from allsky_core.calibration.model import (
    angles_from_rotation,
    camera_to_parameters,
    mount_from_angles,
    parameter_names,
    project_parameters,
    rotation_from_angles,
)
from allsky_core.errors import DegenerateGeometryError, InputError, TooFewPointsError

SIZE = 256
FAMILIES = ("equidistant", "equisolid", "orthographic", "stereographic")
LAT, LON, ALT = 53.28, -9.06, 20.0
TRACK_UTC = [f"2026-06-21T{h:02d}:{m:02d}:00Z" for h in range(5, 20) for m in (0,)]


def true_camera(projection, fov, heading=12.0, tilt=0.6, tilt_az=60.0):
    lens = Lens.from_fov(projection, fov, 0.47 * SIZE, SIZE, SIZE, 128.9, 126.2)
    return Camera(lens, Mount(heading, tilt, tilt_az))


def grid_points(cam, sigma, seed):
    mk = GridLayout().positions_enu_m()
    pix, ok = cam.project(mk)
    zen = np.degrees(np.arccos(mk[:, 2] / np.linalg.norm(mk, axis=1)))
    keep = ok & (zen < 60.0)
    rng = np.random.default_rng(seed)
    return mk[keep], pix[keep] + rng.normal(0.0, sigma, pix[keep].shape)


def track_points(cam, sigma, seed):
    d = sun_direction_enu(TRACK_UTC, LAT, LON, ALT)
    pix, ok = cam.project(d)
    keep = ok & (d[:, 2] > 0.05)
    rng = np.random.default_rng(seed)
    return d[keep], pix[keep] + rng.normal(0.0, sigma, pix[keep].shape)


def ring_priors(cam, seed, sigma_centre=0.05):
    """What calibrate_sun_track adds: image-circle centre (and horizon circle for FOV > 180)."""
    rng = np.random.default_rng(seed + 1000)
    out = {"priors": {"cx": (cam.lens.cx + rng.normal(0, sigma_centre), sigma_centre),
                      "cy": (cam.lens.cy + rng.normal(0, sigma_centre), sigma_centre)}}
    if cam.lens.fov_deg > 180:
        az = np.linspace(0, 2 * np.pi, 360, endpoint=False)
        hp, _ = cam.project(np.stack([np.sin(az), np.cos(az), np.zeros_like(az)], axis=-1))
        A = np.column_stack([hp, np.ones(len(hp))])
        s, *_ = np.linalg.lstsq(A, (hp ** 2).sum(1), rcond=None)
        cx, cy = s[0] / 2, s[1] / 2
        r = math.sqrt(s[2] + cx * cx + cy * cy)
        sr = 0.1
        out["horizon_circle"] = (cx + rng.normal(0, sigma_centre), cy + rng.normal(0, sigma_centre),
                                 r + rng.normal(0, sr), sigma_centre, sr)
    return out


def cases():
    for fov in (160.0, 180.0, 190.0):
        for p in FAMILIES:
            if p == "orthographic" and fov > 180:
                continue
            yield p, fov


def test_rotation_parameterisation_matches_mount():
    for h, t, a in [(0, 0, 0), (37.0, 0.8, 120.0), (300.0, 5.0, 275.0)]:
        m = Mount(h, t, a)
        te, tn = t * math.sin(math.radians(a)), t * math.cos(math.radians(a))
        assert np.allclose(rotation_from_angles(h, te, tn), m.rotation, atol=1e-12)
        m2 = mount_from_angles(h, te, tn)
        assert np.allclose(m2.rotation, m.rotation, atol=1e-12)
        assert np.allclose(angles_from_rotation(m.rotation), (h, te, tn), atol=1e-9)


def test_parameter_projection_matches_camera():
    cam = true_camera("polynomial", 190.0)
    cam = Camera(cam.lens.replace(k=(-0.01, 0.002)), cam.mount)
    d = sun_direction_enu(TRACK_UTC, LAT, LON, ALT)
    x = camera_to_parameters(cam)
    assert parameter_names("polynomial", 2) == ["cx", "cy", "f_px", "k1", "k2", "heading_deg", "tilt_east_deg",
                                                 "tilt_north_deg"]
    assert np.allclose(project_parameters(x, "polynomial", d), cam.project(d)[0], atol=1e-9)


@pytest.mark.parametrize("projection,fov", list(cases()))
def test_grid_points_identify_the_family_and_meet_the_goals(projection, fov):
    cam = true_camera(projection, fov)
    d, pix = grid_points(cam, 0.1, 1)
    sel = select_projection(d, pix, SIZE, SIZE, fov)
    assert sel.best_name == projection, sel.scores
    fit = sel.best
    assert fit.rmse_px <= 0.3
    v, tr = fit.values, dict(zip(fit.parameter_names, camera_to_parameters(cam)))
    assert math.hypot(v["cx"] - tr["cx"], v["cy"] - tr["cy"]) <= 0.2
    assert abs(v["heading_deg"] - tr["heading_deg"]) <= 0.1
    assert abs(v["tilt_east_deg"] - tr["tilt_east_deg"]) <= 0.1
    assert abs(v["tilt_north_deg"] - tr["tilt_north_deg"]) <= 0.1


@pytest.mark.parametrize("projection,fov", list(cases()))
def test_sun_track_points_identify_the_family_and_meet_the_goals(projection, fov):
    cam = true_camera(projection, fov)
    d, pix = track_points(cam, 0.1, 2)
    sel = select_projection(d, pix, SIZE, SIZE, fov, pixel_sigma_px=0.1, **ring_priors(cam, 2))
    assert sel.best_name == projection, sel.scores
    fit = sel.best
    assert fit.rmse_px <= 0.3
    v, tr = fit.values, dict(zip(fit.parameter_names, camera_to_parameters(cam)))
    assert abs(v["heading_deg"] - tr["heading_deg"]) <= 0.1
    assert math.hypot(v["tilt_east_deg"] - tr["tilt_east_deg"], v["tilt_north_deg"] - tr["tilt_north_deg"]) <= 0.1


def test_polynomial_lens_is_chosen_as_polynomial():
    lens = Lens.from_fov("polynomial", 190.0, 0.47 * SIZE, SIZE, SIZE, 128.9, 126.2, k=(-0.06, 0.01))
    cam = Camera(lens, Mount(5.0, 0.3, 10.0))
    d, pix = grid_points(cam, 0.1, 3)
    sel = select_projection(d, pix, SIZE, SIZE, 190.0)
    assert sel.best_name.startswith("polynomial"), sel.scores


def test_standard_errors_are_consistent_with_actual_errors_over_seeds():
    # 30 noise seeds, equisolid grid: z-scores of every parameter have a spread in [0.7, 1.4].
    cam = true_camera("equisolid", 180.0)
    tr = camera_to_parameters(cam)
    z = []
    for seed in range(30):
        d, pix = grid_points(cam, 0.15, 200 + seed)
        fit = fit_camera(d, pix, "equisolid", SIZE, SIZE, 180.0)
        z.append((fit.parameters - tr) / np.sqrt(np.diag(fit.covariance)))
    std = np.std(np.array(z), axis=0)
    assert np.all((std > 0.7) & (std < 1.4)), dict(zip(parameter_names("equisolid"), std))


def test_sun_track_standard_errors_are_consistent_over_seeds():
    cam = true_camera("equidistant", 190.0)
    tr = camera_to_parameters(cam)
    z = []
    for seed in range(30):
        d, pix = track_points(cam, 0.2, 300 + seed)
        fit = fit_camera(d, pix, "equidistant", SIZE, SIZE, 190.0, pixel_sigma_px=0.2, **ring_priors(cam, seed))
        z.append((fit.parameters - tr) / np.sqrt(np.diag(fit.covariance)))
    std = np.std(np.array(z), axis=0)
    assert np.all((std > 0.7) & (std < 1.4)), dict(zip(parameter_names("equidistant"), std))


def test_outliers_are_rejected():
    cam = true_camera("stereographic", 180.0)
    d, pix = grid_points(cam, 0.1, 4)
    pix[::25] += 3.0
    fit = fit_camera(d, pix, "stereographic", SIZE, SIZE, 180.0)
    assert not fit.inliers[::25].any()
    assert fit.rmse_px < 0.2


def test_too_few_points():
    cam = true_camera("equidistant", 180.0)
    d, pix = track_points(cam, 0.1, 5)
    with pytest.raises(TooFewPointsError, match="needs at least"):
        fit_camera(d[:3], pix[:3], "equidistant", SIZE, SIZE, 180.0)


def test_collinear_points():
    d = np.stack([np.linspace(0.1, 0.6, 10), np.zeros(10), np.ones(10)], axis=1)
    pix = np.stack([np.linspace(60, 120, 10), np.full(10, 128.0)], axis=1)
    with pytest.raises(DegenerateGeometryError, match="collinear"):
        fit_camera(d, pix, "equidistant", SIZE, SIZE, 180.0)


def test_bad_inputs():
    with pytest.raises(InputError, match="directions_enu"):
        fit_camera(np.zeros((5, 2)), np.zeros((5, 2)), "equidistant", SIZE, SIZE, 180.0)
    with pytest.raises(InputError, match="orthographic"):
        fit_camera(np.ones((9, 3)), np.random.default_rng(0).random((9, 2)), "orthographic", SIZE, SIZE, 190.0)
    with pytest.raises(InputError, match="n_k"):
        fit_camera(np.ones((9, 3)), np.random.default_rng(0).random((9, 2)), "polynomial", SIZE, SIZE, 190.0, n_k=7)


def test_pixel_zenith_sigma_propagates_scale_and_tilt():
    from allsky_core.calibration import Calibration
    from allsky_core.calibration.model import camera_to_parameters, mount_from_angles
    from allsky_core.camera import Camera
    from allsky_core.lens import Lens

    cam = Camera(Lens("equidistant", 80.0, 128.0, 127.0, 256, 256, 180.0), mount_from_angles(0.0, 0.0, 0.0))
    names = ("cx", "cy", "f_px", "heading_deg", "tilt_east_deg", "tilt_north_deg")
    x = camera_to_parameters(cam)
    pix = np.array([[128.0 + 80.0 * np.radians(40.0), 127.0]])  # 40 deg off the zenith along +u

    def cal(cov):
        return Calibration(cam, "test", names, x, np.asarray(cov, float), np.zeros((0, 2)), 1.0, 0.0, {})

    # Scale only: theta = r / f, so sigma_theta = theta * sigma_f / f.
    s = cal(np.diag([0, 0, 0.8 ** 2, 0, 0, 0])).pixel_zenith_sigma_deg(pix)
    assert s[0] == pytest.approx(40.0 * 0.8 / 80.0, rel=1e-3)
    # Tilt only (0.3 deg per component): a pixel's zenith angle moves by the tilt along its azimuth.
    s = cal(np.diag([0, 0, 0, 0, 0.3 ** 2, 0.3 ** 2])).pixel_zenith_sigma_deg(pix)
    assert s[0] == pytest.approx(0.3, rel=2e-2)
    # Unknown covariance: NaN, not a false precision.
    assert np.isnan(cal(np.full((6, 6), np.nan)).pixel_zenith_sigma_deg(pix)[0])
