"""Sun-track standard errors against the actual errors, and the projection choice with many frames.

* The image circle's centre: its least-squares standard error treats the edge points as independent
  and claims 0.005 px; the delete-a-sector jackknife with the common-shift floor
  (:func:`edge_centre_sigma_px`) must match the actual errors over sub-pixel positions and noise
  seeds (analytic images, calib_skysim, 128 px).
* A whole analytic sun track over several seeds (principal point, heading, times and noise drawn per
  seed, so that the quantisation errors are independent samples): z-scores of the principal point.
* Many frames: a lone low sun near the rim of a FOV 180 lens, 1 px off (bloom cut by the rim), must
  not make a polynomial win the selection (points only, no images).

The rendered figures are in ``bench/bench_calibration.py --suntrack``.
"""

import math

import numpy as np
import pytest

import calib_skysim as S
from allsky_core.calibration import calibrate_sun_track, select_projection, sun_direction_enu
from allsky_core.calibration.edges import EDGE_SYSTEMATIC_FLOOR_PX, detect_image_circle, edge_centre_sigma_px
from allsky_core.calibration.model import (
    camera_to_parameters,
    fit_camera,
    normalised_residual_chi2,
    parameter_names,
)
from allsky_core.calibration.sun import sun_quantisation_sigma_px
from allsky_core.calibration.suntrack import _select_rejecting
from allsky_core.errors import InputError, TooFewPointsError

LAT, LON, ALT = 53.28, -9.06, 20.0


def test_edge_centre_sigma_matches_image_circle_errors():
    z_jk, z_fit = [], []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        cam = S.camera("equidistant", 180.0, size=128, cx_off=rng.uniform(-0.5, 0.5), cy_off=rng.uniform(-0.5, 0.5))
        c = detect_image_circle(S.render(cam, seed=seed, ss=3))
        err = np.array([c.cx - cam.lens.cx, c.cy - cam.lens.cy])
        s = edge_centre_sigma_px(c, floor_px=EDGE_SYSTEMATIC_FLOOR_PX)
        assert np.all(s >= [c.sigma_cx, c.sigma_cy])
        z_jk.append(err / s)
        z_fit.append(err / np.array([c.sigma_cx, c.sigma_cy]))
    rms_jk = math.sqrt(np.mean(np.square(z_jk)))
    rms_fit = math.sqrt(np.mean(np.square(z_fit)))
    assert 0.6 <= rms_jk <= 1.6
    assert rms_fit > 1.6  # the independent-points error is too small
    assert np.mean(np.abs(z_jk) < 1.96) >= 0.85


def test_edge_centre_sigma_errors():
    cam = S.camera("equidistant", 180.0, size=64)
    c = detect_image_circle(S.render(cam, seed=1, ss=2))
    with pytest.raises(InputError, match="sectors: expected at least 4 sectors, got 3"):
        edge_centre_sigma_px(c, sectors=3)
    with pytest.raises(InputError, match="floor_px: expected a non-negative standard error, got -0.1"):
        edge_centre_sigma_px(c, floor_px=-0.1)
    from allsky_core.calibration.circle import fit_circle_geometric

    phi = np.degrees(np.arctan2(c.points_px[:, 1] - c.cy, c.points_px[:, 0] - c.cx))
    arc = fit_circle_geometric(c.points_px[np.abs(phi) < 40.0])  # an 80 deg arc: 2 of 8 sectors
    with pytest.raises(TooFewPointsError, match="fill only 2 of 8 sectors"):
        edge_centre_sigma_px(arc, sectors=8)


def _jittered_track(seed, size=128):
    rng = np.random.default_rng(seed)
    cam = S.camera("equidistant", 190.0, size=size, cx_off=rng.uniform(-0.5, 0.5), cy_off=rng.uniform(-0.5, 0.5),
                   heading_deg=rng.uniform(0.0, 360.0), tilt_deg=0.7, tilt_azimuth_deg=rng.uniform(0.0, 360.0))
    m0 = int(rng.integers(0, 60))
    times = [f"2026-06-21T{6 + (m0 + 120 * k) // 60:02d}:{(m0 + 120 * k) % 60:02d}:00Z" for k in range(6)]
    dirs = sun_direction_enu(times, LAT, LON, ALT)
    imgs = [S.render(cam, seed=100 * seed + i, ss=2, sun_dir=d, sun_radius_deg=0.8) for i, d in enumerate(dirs)]
    return cam, imgs, times, {"projection": "equidistant", "fov_deg": 190.0, "width": size, "height": size}


def test_sun_track_principal_point_z_scores_over_seeds():
    z = []
    for seed in range(5):
        cam, imgs, times, spec = _jittered_track(seed)
        truth = dict(zip(parameter_names("equidistant"), camera_to_parameters(cam)))
        cal = calibrate_sun_track(imgs, times, spec, LAT, LON, ALT, candidates=(("equidistant", 0),),
                                  sun_radius_deg=0.8)
        assert cal.diagnostics["image_circle"]["edge_sigma"] == "jackknife"
        z += [(cal.values[n] - truth[n]) / cal.sigma(n) for n in ("cx", "cy")]
    # 0.64 here (the analytic rims are cleaner than rendered ones, for which the floor was measured);
    # with edge_sigma="fixed" 0.24.
    assert 0.6 <= math.sqrt(np.mean(np.square(z))) <= 1.6
    assert np.all(np.abs(z) < 3.0)


def test_sun_track_edge_sigma_option():
    cam, imgs, times, spec = _jittered_track(0, size=64)
    with pytest.raises(InputError, match="edge_sigma: expected 'jackknife' or 'fixed', got 'none'"):
        calibrate_sun_track(imgs, times, spec, LAT, LON, ALT, edge_sigma="none")


def _many_frames(projection, seed, bias_px):
    """29 sun pixels of a level FOV 180 lens (05:00-19:00 every 30 min), the lowest moved inwards."""
    times = [f"2026-06-21T{5 + k // 2:02d}:{30 * (k % 2):02d}:00Z" for k in range(29)]
    dirs = sun_direction_enu(times, LAT, LON, ALT)
    cam = S.camera(projection, 180.0, size=128, heading_deg=12.0)
    lens = cam.lens
    pix, ok = cam.project(dirs)
    gap = lens.radius_px - np.hypot(pix[:, 0] - lens.cx, pix[:, 1] - lens.cy)
    m = ok & (dirs[:, 2] > 0) & (gap > 2.0)  # calibrate_sun_track's rim margin
    d, p = dirs[m], pix[m]
    sig = np.array([sun_quantisation_sigma_px(lens, q) for q in p])
    rng = np.random.default_rng(seed)
    p = p + rng.normal(0.0, 1.0, p.shape) * sig[:, None]
    low = int(np.argmin(d[:, 2]))
    radial = (p[low] - [lens.cx, lens.cy]) / np.linalg.norm(p[low] - [lens.cx, lens.cy])
    p[low] -= bias_px * radial
    priors = {"cx": (lens.cx + rng.normal(0.0, 0.02), 0.02), "cy": (lens.cy + rng.normal(0.0, 0.02), 0.02)}
    spec = {"projection": projection, "fov_deg": 180.0, "width": 128, "height": 128}
    return cam, d, p, sig, priors, spec, low


@pytest.mark.parametrize("projection,seed", [("equidistant", 0), ("stereographic", 1), ("equisolid", 2)])
def test_many_frames_a_rim_sun_does_not_make_a_polynomial_win(projection, seed):
    cam, d, p, sig, priors, spec, low = _many_frames(projection, seed, bias_px=1.0)
    # The trap: without rejection a polynomial bends to the lone rim sun and wins by the criterion,
    # and under that polynomial the frame's normalised residual passes the 99.9 % test.
    plain = select_projection(d, p, 128, 128, 180.0, pixel_sigma_px=sig, priors=priors, initial=cam)
    assert plain.best_name.startswith("polynomial")
    assert normalised_residual_chi2(plain.best, d, sig)[low] < 13.8
    sel, keep, dropped = _select_rejecting(d, p, sig, spec, {"priors": priors}, initial=cam)
    assert sel.best_name == projection
    assert list(dropped) == [low] and not keep[low]


def test_many_frames_clean_tracks_keep_every_frame_and_a_real_polynomial():
    cam, d, p, sig, priors, spec, low = _many_frames("equidistant", 3, bias_px=0.0)
    sel, keep, dropped = _select_rejecting(d, p, sig, spec, {"priors": priors})
    assert sel.best_name == "equidistant" and not dropped
    # A lens that no family describes is still found to be a polynomial, with every frame kept.
    times = [f"2026-06-21T{5 + k // 2:02d}:{30 * (k % 2):02d}:00Z" for k in range(29)]
    dirs = sun_direction_enu(times, LAT, LON, ALT)
    cam = S.camera("polynomial", 180.0, size=128, heading_deg=12.0, k=(0.03, -0.01))
    pix, ok = cam.project(dirs)
    lens = cam.lens
    m = ok & (dirs[:, 2] > 0) & (lens.radius_px - np.hypot(pix[:, 0] - lens.cx, pix[:, 1] - lens.cy) > 2.0)
    rng = np.random.default_rng(4)
    pts = pix[m] + rng.normal(0.0, 0.18, (int(m.sum()), 2))
    sel, keep, dropped = _select_rejecting(dirs[m], pts, np.full(int(m.sum()), 0.18), dict(spec, projection="equidistant"),
                                           {"priors": {"cx": (lens.cx, 0.02), "cy": (lens.cy, 0.02)}})
    assert sel.best_name.startswith("polynomial") and not dropped


def test_normalised_residual_is_the_drop_of_the_chi_square_without_the_point():
    cam, d, p, sig, priors, spec, low = _many_frames("equidistant", 5, bias_px=0.6)
    fit = fit_camera(d, p, "equidistant", 128, 128, 180.0, initial=cam, pixel_sigma_px=sig, priors=priors,
                     reject_outliers=False)
    w = normalised_residual_chi2(fit, d, sig)
    rss = fit.sigma0_px ** 2 * (fit.n_observations - fit.n_unknowns)
    for i in (low, 10):
        keep = np.arange(len(d)) != i
        f2 = fit_camera(d[keep], p[keep], "equidistant", 128, 128, 180.0, initial=cam, pixel_sigma_px=sig[keep],
                        priors=priors, reject_outliers=False)
        rss2 = f2.sigma0_px ** 2 * (f2.n_observations - f2.n_unknowns)
        assert w[i] == pytest.approx(rss - rss2, rel=0.02, abs=0.02)
    plain = np.sum((fit.residuals_px / sig[:, None]) ** 2, axis=1)
    assert np.all(w >= plain - 1e-9)
