"""Calibration figures: accuracy against the issue-3 goals, and timings.

Run ``.venv/bin/python bench/bench_calibration.py [--rendered] [--study] [--sweeps]``.
Analytic cases use tests/calibration/calib_skysim.py (supersampled sky through a
known Camera, Poisson-Gaussian noise, 8 bit); ``--rendered`` also renders the
built-in ``calib_grid`` and ``sun_track`` scenes at 256 px (about 15 s);
``--study`` renders 20 study-like scenes (``scenes/studies/scenes/pair.toml``
with clouds, two stations, two frames; 128 and 256 px, 4 spp; about 2 min) and
scores ``auto_calibrate`` on every station and frame (heading median and P95,
horizon radius, hidden suns); ``--sweeps`` runs the long rendered sweeps that
were tests (four families at FOV 180 from grid and sun track; 30 grid seeds for
the z-scores; about 3 min); ``--coverage`` renders 8 pair.toml scenes (128 px,
4 spp; about 20 s) and prints ``auto_calibrate``'s z-scores with one and two
frames and the 95 % coverage of the pixel zenith angle, with the scale-only
sigma and with :meth:`Calibration.pixel_zenith_sigma_deg`, plus 12 grid seeds
at 128 px and 10 at 256 px (z-scores with and without the centroid systematic);
``--suntrack`` renders eight variants of ``sun_track`` (four families at FOV 180
level, FOV 190 tilted 1.5 deg, FOV 180 tilted 1 deg, stereographic FOV 190) with
two noise seeds at 128 and 256 px (about 4 min; ``--frames N`` for N frames from
05 to 19 UTC) and prints the sun-track heading and tilt errors, z-scores, 95 %
coverage, and ``auto_calibrate`` on three single frames of each; ``--cache DIR``
keeps and reuses the renders (then about 1 min), ``--dump FILE`` writes the
per-track errors, ``--seeds N``, ``--sizes 128,256`` and ``--jitter`` (principal
point, heading and times drawn per seed, for independent samples).

Last measured, the scene's 57 frames (the sun every 15 min, 05-19 UTC; ``--suntrack --jitter
--seeds 4 --sizes 256``: 32 independent tracks over the 8 geometries, about 25 min with rendering,
2 min from the cache; truth only to score):

* family 32/32; reprojection RMSE median 0.264 / P95 0.295 / max 0.300 px (an orthographic track,
  0.3004: near its rim the sun is squeezed radially to a fraction of a pixel, so its centroid is
  quantised); zenith pixel error median 0.022 / max 0.081 px;
* heading |err| median 0.011 / max 0.033 deg (FOV 180), 0.015 / 0.046 (FOV 190); tilt median
  0.024 / max 0.090 deg (FOV 180), 0.017 / 0.055 (FOV 190): every track within the 0.1 deg goals;
* z rms cx / cy / heading / tilt (both axes) 0.72 / 0.71 / 0.84 / 0.72, 95 % coverage 1.00 / 1.00 /
  0.97 / 1.00 (z mean cy -0.47, heading -0.19, tilt north +0.27);
* ``auto_calibrate`` on single frames (a quarter, half and three quarters through): heading |err|
  median 0.17 deg, P95 0.93 (FOV 180) and 0.36 deg (FOV 190).

The figures below are from the earlier nine-frame scene (06-18 UTC every 90 min) and ``--frames N``.

Nine frames (``--suntrack``, 8 geometries x 2 seeds; truth only to score; z rms and 95 %
coverage per group cx / cy / heading / tilt (both axes)):

* 128 px: heading |err| median 0.042 / max 0.088 deg (FOV 180), 0.061 / 0.105 (FOV 190); tilt median
  0.115 / max 0.140 deg (FOV 180), 0.026 / 0.062 (FOV 190); z rms 1.18 / 0.73 / 0.66 / 0.72, coverage
  0.94 / 1.00 / 1.00 / 1.00; family 16/16.
* 256 px: heading median 0.028 / max 0.067 deg (FOV 180), 0.047 / 0.059 (FOV 190); tilt median
  0.071 / max 0.088 deg (FOV 180), 0.024 / 0.045 (FOV 190); z rms 0.80 / 0.78 / 0.70 / 0.75, coverage
  0.94 / 1.00 / 1.00 / 1.00; family 16/16.
* The two noise seeds of a geometry give nearly the same errors (the sun's and the rim's quantisation
  repeat), so those are 8 samples; ``--jitter --seeds 4`` (principal point, heading and times drawn per
  seed; 32 independent tracks per size): z rms 0.96 / 0.65 / 0.77 / 0.77, coverage 0.97 / 0.97 / 1.00 /
  1.00 at 128 px; 0.84 / 0.71 / 0.73 / 0.79, coverage 0.97 / 1.00 / 1.00 / 1.00 at 256 px; family
  30/32 and 32/32 (two 9-frame tracks at 128 px chose polynomial-3 by 4.5-5 BIC: no single outlier,
  several frames 2-2.5 sigma off); heading max 0.171 deg and tilt max 0.267 deg at 128 px (with the
  second pass on the rim, see below).
* Before the sector jackknife (the fixed 0.05 px ``EDGE_SYSTEMATIC_PX`` floor on the image circle's
  and horizon's centres, same 9-frame renders): z rms 0.69 / 0.39 / 0.71 / 0.63 at 128 px, 0.60 / 0.50
  / 0.73 / 0.58 at 256 px, coverage 1.00 everywhere (too conservative: centre errors are 0.002-0.025 px
  on level cameras).
* 29 frames (``--frames 29``, 128 px, 2 seeds): heading median 0.019 / max 0.047 deg (FOV 180), 0.040 /
  0.090 (FOV 190); tilt median 0.053 / max 0.126 deg (FOV 180), 0.034 / 0.058 (FOV 190); z rms 1.12 /
  0.55 / 0.78 / 0.86, coverage 0.94 / 1.00 / 1.00 / 0.94; family 15/16 (one orthographic track:
  polynomial-1 by 2.3). Before the outlier judge under the family, 7 of 16 chose a polynomial: a lone
  sun 3-4 px from a FOV 180 rim (bloom cut by the rim, 0.6-1.1 px off) that a polynomial bends to.
* Information limit at 128 px, FOV 180 level (a-priori standard errors from the normal matrix, equidistant):
  tilt 0.081 / 0.100 deg per axis with 9 frames (0.077 / 0.095 with an exact principal point), 0.050 /
  0.061 with 29 (0.043 / 0.053); heading 0.079 (9) and 0.042 (29). A 2-D tilt within 0.1 deg for 95 %
  of tracks needs 0.041 deg per axis (2.45 sigma), i.e. 40 (exact principal point) to 55 frames at 128 px (the sun centroid,
  0.15 px, is 0.23 deg there); heading within 0.1 deg (1.96 sigma) needs about 0.05 deg, i.e. 29 frames.
  At 256 px, 9 frames: tilt 0.057 / 0.069, heading 0.060 deg.
* The image circle of a tilted FOV 180 lens (a sliver of ground, up to 0.7 px wide at 128 px for 1 deg,
  inside the low rim) was 0.07 px off (per-frame mean, cx, 128 and 256 px), a bias smooth around the ring
  that the jackknife saw only in part (cx z up to -4.5): the rim points are pulled in by about 0.3 times
  the sliver's width. A second pass refits the circle on the rim points that see sky under the first
  fit's camera (``rim_above_horizon``, :func:`allsky_core.calibration.edges.circle_above_horizon`); with
  the true camera the per-frame centre error of that geometry is -0.024 / -0.011 px (mean) at 128 px and
  -0.007 / +0.013 px at 256 px, level cameras unchanged. ``--jitter --seeds 4``, 9 frames, before / after:
  z rms cx 1.25 / 0.96 (128 px), 0.90 / 0.84 (256 px); tilt coverage 0.98 / 1.00 at both sizes; FOV 180
  tilt max 0.257 / 0.267 deg, P95 0.232 / 0.218 at 128 px, max 0.178 / 0.152, P95 0.124 / 0.117 at 256 px
  (the tilted geometry, seeds 1-4: 0.118 0.178 0.053 0.049 / 0.055 0.152 0.065 0.070 deg at 256 px);
  heading, FOV 190 and the families unchanged. 29 frames at 256 px (``--frames 29 --jitter --seeds 4``):
  that geometry's seed 2 went from 0.150 to 0.121 deg tilt (sigma 0.043 / 0.050 per axis; the one
  track of 32 still over 0.1 deg); all tracks: heading max 0.072 / P95 0.055 deg (FOV 180), 0.048 /
  0.047 (FOV 190), tilt max 0.121 / P95 0.070 (FOV 180), 0.054 / 0.053 (FOV 190); z rms 0.72 / 0.66 /
  0.88 / 0.72, coverage 0.97 / 1.00 / 0.97 / 0.98; family 32/32.
* Single images (``--study``): heading median 0.12 / P95 0.30 deg at 256 px,
  0.26 / 0.67 deg at 128 px; the sun centroid is at its information limit
  there (bloom pools the excess of the touched pixels: only the set of pixels
  the 0.53 deg disc touches is seen, 0.15-0.21 px rms per axis, see
  :func:`allsky_core.calibration.sun.sun_quantisation_sigma_px`; a fit of the
  circumsolar aureole outside the bloom was 0.5-1 px off).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "calibration"))

import calib_skysim as S  # noqa: E402

from allsky_core import Camera, Lens, Mount  # noqa: E402
from allsky_core.calibration import (  # noqa: E402
    GridLayout,
    auto_calibrate,
    calibrate_grid,
    calibrate_sun_track,
    detect_horizon,
    detect_image_circle,
    fit_camera,
    select_projection,
    sun_direction_enu,
    thesis_calibration,
)
from allsky_core.calibration.model import camera_to_parameters, parameter_names  # noqa: E402
from allsky_core.lens import radius_from_theta  # noqa: E402

FAM = ("equidistant", "equisolid", "orthographic", "stereographic")
LAT, LON, ALT = 53.28, -9.06, 20.0


def horizon_truth(cam):
    az = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    p, _ = cam.project(np.stack([np.sin(az), np.cos(az), np.zeros_like(az)], axis=-1))
    A = np.column_stack([p, np.ones(len(p))])
    s, *_ = np.linalg.lstsq(A, (p ** 2).sum(1), rcond=None)
    return np.array([s[0] / 2, s[1] / 2]), math.sqrt(s[2] + s[0] ** 2 / 4 + s[1] ** 2 / 4)


def circles():
    print("== image circle (FOV <= 180) and horizon (FOV > 180, trees and masts), analytic 256 px")
    for fov in (160.0, 180.0):
        for p in FAM:
            cam = S.camera(p, fov)
            t = time.perf_counter()
            c = detect_image_circle(S.render(cam, seed=1, ss=3))
            print(f"  circle  {p:13s} {fov:5.0f}  zenith err {math.hypot(c.cx - cam.lens.cx, c.cy - cam.lens.cy):.3f} px"
                  f"  radius err {100 * (c.radius_px / cam.lens.radius_px - 1):+.3f} %  ({time.perf_counter() - t:.2f} s)")
    for fov in (190.0, 200.0):
        for p in FAM[:2] + FAM[3:]:
            cam = S.camera(p, fov, tilt_deg=0.8, tilt_azimuth_deg=40.0)
            img = S.render(cam, seed=2, ss=3, obstacles=[(30.0, 10.0, 8.0), (200.0, 3.0, 20.0), (100.0, 20.0, 4.0)])
            c = detect_image_circle(img)
            ratio = float(radius_from_theta(p, math.pi / 2, 1) / radius_from_theta(p, math.radians(fov / 2), 1))
            hz = detect_horizon(img, c.centre, c.radius_px * ratio, outer_limit_px=0.5 * c.radius_px * (1 + ratio))
            z, r = horizon_truth(cam)
            print(f"  horizon {p:13s} {fov:5.0f}  zenith err {math.hypot(hz.cx - z[0], hz.cy - z[1]):.3f} px"
                  f"  radius err {100 * (hz.radius_px / r - 1):+.3f} %  sigma {hz.sigma_cx:.3f} px")


def points():
    print("== projection choice and orientation from points (noise 0.1 px), analytic")
    mk = GridLayout(marker_standoff_m=0.0).positions_enu_m()
    utc = [f"2026-06-21T{h:02d}:00:00Z" for h in range(5, 20)]
    sun = sun_direction_enu(utc, LAT, LON, ALT)
    ok_grid = ok_track = n = 0
    for fov in (160.0, 180.0, 190.0):
        for p in FAM:
            if p == "orthographic" and fov > 180:
                continue
            cam = Camera(Lens.from_fov(p, fov, 120.3, 256, 256, 128.9, 126.2), Mount(12.0, 0.6, 60.0))
            tr = camera_to_parameters(cam)
            rng = np.random.default_rng(1)
            pix, ok = cam.project(mk)
            zen = np.degrees(np.arccos(mk[:, 2] / np.linalg.norm(mk, axis=1)))
            keep = ok & (zen < 60)
            sel = select_projection(mk[keep], pix[keep] + rng.normal(0, 0.1, pix[keep].shape), 256, 256, fov)
            e = sel.best.parameters - tr if sel.best_name == p else np.full(6, np.nan)
            pix, ok = cam.project(sun)
            keep = ok & (sun[:, 2] > 0.05)
            pri = {"cx": (cam.lens.cx, 0.05), "cy": (cam.lens.cy, 0.05)}
            sel2 = select_projection(sun[keep], pix[keep] + rng.normal(0, 0.1, pix[keep].shape), 256, 256, fov,
                                     pixel_sigma_px=0.1, priors=pri)
            e2 = sel2.best.parameters - tr if sel2.best_name == p else np.full(6, np.nan)
            n += 1
            ok_grid += sel.best_name == p
            ok_track += sel2.best_name == p
            print(f"  {p:13s} {fov:5.0f}  grid -> {sel.best_name:13s} rmse {sel.best.rmse_px:.3f} heading err "
                  f"{e[3]:+.4f} tilt err {math.hypot(e[4], e[5]):.4f} | track -> {sel2.best_name:13s} rmse "
                  f"{sel2.best.rmse_px:.3f} heading err {e2[3]:+.4f} tilt err {math.hypot(e2[4], e2[5]):.4f} deg")
    print(f"  identified: grid {ok_grid}/{n}, sun track {ok_track}/{n}")
    cam = Camera(Lens.from_fov("equisolid", 180.0, 120.3, 256, 256, 128.9, 126.2), Mount(12.0, 0.6, 60.0))
    tr = camera_to_parameters(cam)
    pix0, ok = cam.project(mk)
    zen = np.degrees(np.arccos(mk[:, 2] / np.linalg.norm(mk, axis=1)))
    keep = ok & (zen < 60)
    z = []
    for seed in range(30):
        rng = np.random.default_rng(200 + seed)
        f = fit_camera(mk[keep], pix0[keep] + rng.normal(0, 0.15, pix0[keep].shape), "equisolid", 256, 256, 180.0)
        z.append((f.parameters - tr) / np.sqrt(np.diag(f.covariance)))
    std = np.std(np.array(z), axis=0)
    print("  z-score std over 30 seeds (grid, equisolid):",
          ", ".join(f"{k} {v:.2f}" for k, v in zip(parameter_names("equisolid"), std)))


def thesis_bias():
    print("== thesis calibration (equidistant, 90 deg at the horizon circle): worst zenith-angle bias")
    for fov in (180.0, 190.0):
        for p in FAM:
            if p == "orthographic" and fov > 180:
                continue
            cam = Camera(Lens.from_fov(p, fov, 120.0, 256, 256, 127.3, 128.6))
            az = np.linspace(0.3, 2 * np.pi + 0.3, 5, endpoint=False)
            hp, _ = cam.project(np.stack([np.sin(az), np.cos(az), np.zeros_like(az)], axis=-1))
            tc = thesis_calibration(hp, 256, 256)
            zt, _ = cam.zenith_azimuth_maps()
            for corrected in (False, True):
                zh, _ = tc.zenith_azimuth_maps(corrected=corrected)
                ok = np.isfinite(zt) & np.isfinite(zh)
                b = np.degrees(zh - zt)[ok]
                print(f"  {p:13s} fov {fov:5.0f} {'with 1.25' if corrected else 'plain    '}: worst {np.max(np.abs(b)):6.2f}"
                      f" deg, mean {np.mean(b):+6.2f} deg")


def rendered():
    from allsky_core.io import read_image
    from synth.render import render_scene

    print("== rendered scenes, 256 px (Mitsuba, camera response with sensor noise)")
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("calib_grid", "sun_track"):
            t = time.perf_counter()
            root = render_scene(name, pathlib.Path(tmp) / name, size=256, progress=False)
            t_render = time.perf_counter() - t
            sdir = root / "A"
            obs = json.loads((sdir / "observation.json").read_text())
            truth = json.loads((sdir / "truth" / "truth.json").read_text())
            cam = Camera.from_dict(truth["camera"])
            imgs = [read_image(sdir / f["image"]) for f in obs["frames"]]
            p = obs["position"]
            t = time.perf_counter()
            if name == "calib_grid":
                cal = calibrate_grid(imgs[0], obs["lens"], GridLayout())
            else:
                cal = calibrate_sun_track(imgs, [f["utc"] for f in obs["frames"]], obs["lens"], p["latitude_deg"],
                                          p["longitude_deg"], p["altitude_m"])
            t_cal = time.perf_counter() - t
            tr = dict(zip(cal.parameter_names, camera_to_parameters(cam)))
            v = cal.values
            zt, _ = cam.project(np.array([0.0, 0.0, 1.0]))
            print(f"  {name}: render {t_render:.1f} s, calibrate {t_cal:.1f} s, projection {cal.diagnostics['candidate']}"
                  f" (true {cam.lens.projection}), rmse {cal.rmse_px:.3f} px, zenith err "
                  f"{math.hypot(*(cal.zenith_pixel - zt)):.3f} px, f err {100 * (v['f_px'] / tr['f_px'] - 1):+.3f} %, "
                  f"heading err {v['heading_deg'] - tr['heading_deg']:+.4f} +- {cal.sigma('heading_deg'):.4f} deg, "
                  f"tilt err {math.hypot(v['tilt_east_deg'] - tr['tilt_east_deg'], v['tilt_north_deg'] - tr['tilt_north_deg']):.4f} deg")
            if name == "sun_track":
                utcs = [f["utc"] for f in obs["frames"]]
                for i in (utcs.index("2026-06-21T10:30:00Z"), utcs.index("2026-06-21T15:00:00Z")):
                    a = auto_calibrate(imgs[i], obs["lens"], obs["frames"][i]["utc"], p["latitude_deg"],
                                       p["longitude_deg"], p["altitude_m"])
                    z, r = horizon_truth(cam)
                    print(f"  auto frame {i}: zenith err {math.hypot(*(a.zenith_pixel - zt)):.3f} px, horizon radius err "
                          f"{100 * (a.diagnostics['horizon_radius_px'] / r - 1):+.3f} %, heading err "
                          f"{a.values['heading_deg'] - tr['heading_deg']:+.3f} +- {a.sigma('heading_deg'):.3f} deg, tilt err "
                          f"{math.hypot(a.values['tilt_east_deg'] - tr['tilt_east_deg'], a.values['tilt_north_deg'] - tr['tilt_north_deg']):.3f} deg")


def study_cases():
    """Factor values of the study-like scenes (pair.toml): FOV 180 lenses and tilted FOV 190 cameras."""
    cases = [dict(projection=p, fov_deg=180.0, seed=s, cloud_base_m=1500)
             for p in FAM for s in (1, 2)]
    cases += [dict(fov_deg=190.0, tilt_deg=t, heading_deg=h, seed=s)
              for t, h, s in ((0.0, 0.0, 1), (1.5, 5.0, 2), (3.0, 0.0, 3), (1.5, 0.0, 4))]
    # Low clouds: the sun is near or behind a cloud for station B.
    cases += [dict(projection=p, fov_deg=180.0, seed=s, cloud_base_m=500)
              for p in ("equidistant", "stereographic") for s in (1, 2, 3)]
    cases += [dict(fov_deg=190.0, tilt_deg=2.0, seed=s, cloud_base_m=500) for s in (1, 2)]
    return cases


def study(sizes=(128, 256)):
    import tomllib

    from synth.harness.factors import apply_scene_factors
    from allsky_core.io import read_image
    from synth.render import render_scene

    from allsky_core.calibration.model import tilt_vector_from_mount
    from allsky_core.errors import NoDetectionError

    base = tomllib.loads((ROOT / "scenes" / "studies" / "scenes" / "pair.toml").read_text())
    print("== auto_calibrate on study-like scenes (pair.toml, clouds, noise, 4 spp); truth read only to score")
    with tempfile.TemporaryDirectory() as tmp:
        for size in sizes:
            rows = {"single": [], "two frames": []}
            t_render = 0.0
            for k, c in enumerate(study_cases()):
                t = time.perf_counter()
                root = render_scene(apply_scene_factors(base, c), pathlib.Path(tmp) / f"{size}_{k}", size=size,
                                    spp=4, progress=False)
                t_render += time.perf_counter() - t
                for st in ("A", "B"):
                    sdir = root / st
                    obs = json.loads((sdir / "observation.json").read_text())
                    cam = Camera.from_dict(json.loads((sdir / "truth" / "truth.json").read_text())["camera"])
                    imgs = [read_image(sdir / f["image"]) for f in obs["frames"]]
                    utcs = [f["utc"] for f in obs["frames"]]
                    p = obs["position"]
                    runs = [("single", i, {}) for i in range(len(imgs))]
                    runs.append(("two frames", 0, {"extra_frames": list(zip(imgs[1:], utcs[1:]))}))
                    for mode, i, kw in runs:
                        args = (imgs[i], obs["lens"], utcs[i], p["latitude_deg"], p["longitude_deg"], p["altitude_m"])
                        try:
                            cal = auto_calibrate(*args, **kw)
                            sun = True
                        except NoDetectionError:
                            cal = auto_calibrate(*args, compass_heading_deg=0.0, **kw)
                            sun = False
                        dh = (cal.values["heading_deg"] - cam.mount.heading_deg + 180) % 360 - 180
                        te, tn = tilt_vector_from_mount(cam.mount)
                        dt = math.hypot(cal.values["tilt_east_deg"] - te, cal.values["tilt_north_deg"] - tn)
                        rows[mode].append((sun, dh, cal.sigma("heading_deg"), cal.values["f_px"] / cam.lens.f_px - 1,
                                           dt, c["fov_deg"]))
            print(f"  {size} px ({len(study_cases())} scenes x 2 stations, render {t_render:.0f} s):")
            for mode, rr in rows.items():
                a = np.array([r[:5] for r in rr], float)
                fov = np.array([r[5] for r in rr])
                sun = a[:, 0] > 0
                dh = np.abs(a[sun, 1])
                z = a[sun, 1] / a[sun, 2]
                print(f"    {mode:10s}: sun used {sun.sum()}/{len(a)} (else compass); heading |err| median "
                      f"{np.median(dh):.3f} P95 {np.percentile(dh, 95):.3f} max {dh.max():.3f} deg, sigma median "
                      f"{np.median(a[sun, 2]):.3f} deg, |z| > 3: {int(np.sum(np.abs(z) > 3))}")
                for lab, m in (("FOV 180 image circle", fov <= 180), ("FOV 190 horizon", fov > 180)):
                    dr = 100 * a[m, 3]
                    print(f"      {lab}: scale (horizon radius) err mean {dr.mean():+.3f} % [{dr.min():+.3f}, "
                          f"{dr.max():+.3f}]; tilt err median {np.median(a[m, 4]):.3f} max {a[m, 4].max():.3f} deg")


def sweeps():
    """The long rendered sweeps (formerly slow tests), printing figures against the goals."""
    from allsky_core.io import read_image
    from synth.render import render_scene
    from synth.scene import read_scene_dict

    def load(root):
        sdir = pathlib.Path(root) / "A"
        obs = json.loads((sdir / "observation.json").read_text())
        truth = json.loads((sdir / "truth" / "truth.json").read_text())
        return obs, Camera.from_dict(truth["camera"]), [read_image(sdir / f["image"]) for f in obs["frames"]]

    def errs(cal, cam):
        tr = dict(zip(cal.parameter_names, camera_to_parameters(cam)))
        v = cal.values
        zt, _ = cam.project(np.array([0.0, 0.0, 1.0]))
        return (cal.diagnostics["candidate"], cal.rmse_px, math.hypot(*(cal.zenith_pixel - zt)),
                v["heading_deg"] - tr["heading_deg"],
                math.hypot(v["tilt_east_deg"] - tr["tilt_east_deg"], v["tilt_north_deg"] - tr["tilt_north_deg"]))

    print("== rendered family sweep, FOV 180, 256 px (goals: family 4/4, rmse 0.3 px, zenith 0.2 px, "
          "heading and tilt 0.1 deg)")
    with tempfile.TemporaryDirectory() as tmp:
        for proj in FAM:
            for name in ("calib_grid", "sun_track"):
                data, _ = read_scene_dict(name)
                data["stations"][0]["camera"].update(projection=proj, fov_deg=180.0)
                obs, cam, imgs = load(render_scene(data, pathlib.Path(tmp) / f"{name}_{proj}", size=256,
                                                   progress=False))
                if name == "calib_grid":
                    cal = calibrate_grid(imgs[0], obs["lens"], GridLayout())
                else:
                    p = obs["position"]
                    cal = calibrate_sun_track(imgs, [f["utc"] for f in obs["frames"]], obs["lens"],
                                              p["latitude_deg"], p["longitude_deg"], p["altitude_m"])
                c, rmse, dz, dh, dt = errs(cal, cam)
                print(f"  {proj:13s} {name:10s} -> {c:13s} rmse {rmse:.3f} px, zenith {dz:.3f} px, heading "
                      f"{dh:+.3f} deg, tilt {dt:.3f} deg")
        print("== z-scores of the grid calibration over 30 render and noise seeds (256 px; consistent: std ~1)")
        z = []
        for seed in range(30):
            obs, cam, imgs = load(render_scene("calib_grid", pathlib.Path(tmp) / f"g{seed}", size=256,
                                               seed=seed + 1, progress=False))
            cal = calibrate_grid(imgs[0], obs["lens"], GridLayout())
            z.append((cal.parameters - camera_to_parameters(cam)) / np.sqrt(np.diag(cal.covariance)))
        z = np.array(z)
        print("  z std  " + ", ".join(f"{n} {v:.2f}" for n, v in zip(cal.parameter_names, z.std(axis=0))))
        print("  z mean " + ", ".join(f"{n} {v:+.2f}" for n, v in zip(cal.parameter_names, z.mean(axis=0))))
        print("  z rms  " + ", ".join(f"{n} {v:.2f}" for n, v in zip(cal.parameter_names,
                                                                  np.sqrt((z ** 2).mean(axis=0)))))


def coverage():
    """Consistency of the reported standard errors over render/noise seeds (truth read only to score)."""
    import tomllib

    from allsky_core.pipeline.calibrate import zenith_map_records
    from synth.harness.factors import apply_scene_factors
    from allsky_core.io import read_image
    from synth.render import render_scene

    from allsky_core.calibration.model import tilt_vector_from_mount

    base = tomllib.loads((ROOT / "scenes" / "studies" / "scenes" / "pair.toml").read_text())
    cases = [dict(projection=p, fov_deg=180.0, seed=s, cloud_base_m=1500)
             for p in ("equidistant", "equisolid", "stereographic") for s in (1, 2)]
    cases += [dict(fov_deg=190.0, tilt_deg=t, heading_deg=h, seed=s) for t, h, s in ((0.0, 0.0, 1), (1.5, 5.0, 2))]
    names = ("cx", "cy", "f_px", "heading_deg", "tilt_east_deg", "tilt_north_deg")
    print("== auto_calibrate z-scores over 8 pair.toml scenes x 2 stations (128 px, 4 spp; consistent: rms <~ 1)")
    with tempfile.TemporaryDirectory() as tmp:
        stations = []
        for k, c in enumerate(cases):
            root = render_scene(apply_scene_factors(base, c), pathlib.Path(tmp) / f"c{k}", size=128, spp=4,
                                progress=False)
            for st in ("A", "B"):
                sdir = root / st
                obs = json.loads((sdir / "observation.json").read_text())
                cam = Camera.from_dict(json.loads((sdir / "truth" / "truth.json").read_text())["camera"])
                stations.append((obs, cam, [read_image(sdir / f["image"]) for f in obs["frames"]]))
        for mode in ("single", "two frames"):
            z, cov_f, cov_full = [], [], []
            for obs, cam, imgs in stations:
                p, utcs = obs["position"], [f["utc"] for f in obs["frames"]]
                kw = {} if mode == "single" else {"extra_frames": list(zip(imgs[1:], utcs[1:]))}
                cal = auto_calibrate(imgs[0], obs["lens"], utcs[0], p["latitude_deg"], p["longitude_deg"],
                                     p["altitude_m"], **kw)
                te, tn = tilt_vector_from_mount(cam.mount)
                e = cal.parameters - np.array([cam.lens.cx, cam.lens.cy, cam.lens.f_px, cam.mount.heading_deg, te, tn])
                e[3] = (e[3] + 180.0) % 360.0 - 180.0
                z.append(e / np.sqrt(np.diag(cal.covariance)))
                recs = [r for r in zenith_map_records("auto", "A", cal.camera, sigma_f_px=cal.sigma("f_px"))
                        if r["quantity"] == "pixel_zenith_deg"]
                full = cal.pixel_zenith_sigma_deg(np.array([r["pixel"] for r in recs]))
                for r, sf in zip(recs, full):
                    d, _ = cam.unproject(np.array([r["pixel"]]))
                    err = r["estimate"] - math.degrees(math.acos(d[0, 2]))
                    cov_f.append(abs(err) <= 1.96 * r["sigma"])
                    cov_full.append(abs(err) <= 1.96 * sf)
            z = np.array(z)
            print(f"  {mode:10s}: z rms " + ", ".join(f"{n} {v:.2f}" for n, v in zip(names, np.sqrt(np.mean(z ** 2, 0))))
                  + f"; pixel zenith 95 % coverage: scale-only sigma {np.mean(cov_f):.2f}, full propagation "
                  f"{np.mean(cov_full):.2f}")
        for size, n in ((128, 12), (256, 10)):
            rows = {0.0: [], None: []}
            for seed in range(n):
                root = render_scene("calib_grid", pathlib.Path(tmp) / f"g{size}_{seed}", size=size, seed=seed + 1,
                                    progress=False)
                sdir = root / "A"
                obs = json.loads((sdir / "observation.json").read_text())
                cam = Camera.from_dict(json.loads((sdir / "truth" / "truth.json").read_text())["camera"])
                img = read_image(sdir / obs["frames"][0]["image"])
                for s_sys in rows:
                    cal = calibrate_grid(img, obs["lens"], GridLayout(), centroid_systematic_px=s_sys)
                    rows[s_sys].append((cal.parameters - camera_to_parameters(cam)) / np.sqrt(np.diag(cal.covariance)))
            for s_sys, zz in rows.items():
                zz = np.array(zz)
                lab = "without systematic" if s_sys == 0.0 else "with systematic   "
                print(f"  grid {size} px, {n} seeds, {lab}: z mean " + ", ".join(
                    f"{nm} {v:+.2f}" for nm, v in zip(cal.parameter_names, zz.mean(0))) + "; z rms " + ", ".join(
                    f"{v:.2f}" for v in np.sqrt(np.mean(zz ** 2, 0))))


SUNTRACK_CONFIGS = (
    [dict(projection=p, fov_deg=180.0, tilt_deg=0.0, heading_deg=12.0, tilt_azimuth_deg=0.0) for p in FAM]
    + [dict(projection=p, fov_deg=190.0, tilt_deg=1.5, heading_deg=12.0, tilt_azimuth_deg=60.0)
       for p in ("equidistant", "equisolid")]
    + [dict(projection="equidistant", fov_deg=180.0, tilt_deg=1.0, heading_deg=-30.0, tilt_azimuth_deg=200.0),
       dict(projection="stereographic", fov_deg=190.0, tilt_deg=0.0, heading_deg=100.0, tilt_azimuth_deg=0.0)])


def suntrack(sizes=(128, 256), seeds=(1, 2), n_frames=None, cache=None, dump=None, jitter=False,
             **track_options):
    """Sun-track calibration over geometries and noise seeds: accuracy, z-scores, coverage (truth only to score).

    Eight variants of ``scenes/sun_track.toml`` (four families at FOV 180 level; FOV 190 tilted 1.5 deg;
    FOV 180 tilted 1 deg; stereographic FOV 190), each with ``seeds`` render/noise seeds; the scene's
    frames, or ``n_frames`` evenly from 05:00 to 19:00 UTC. Also ``auto_calibrate`` on the frames a
    quarter, half and three quarters through the track.
    ``cache``: a directory where the renders are kept and reused (``<size>_<geometry>_<seed>_<frames>``);
    ``dump``: a JSON file for the per-track errors and standard errors; ``track_options`` go to
    :func:`calibrate_sun_track`. The sun centroid's and the rim's quantisation errors repeat for the
    same geometry whatever the noise seed (two seeds gave nearly equal errors); ``jitter`` moves, per
    seed, the principal point by up to +-2 px (at 512 px), the heading by up to +-15 deg and all frame
    times by up to +-30 min, so that the seeds are independent samples of those errors.
    """
    from allsky_core.io import read_image
    from synth.render import render_scene
    from synth.scene import read_scene_dict

    from allsky_core.calibration.model import tilt_vector_from_mount

    names = ("cx", "cy", "heading_deg", "tilt_east_deg", "tilt_north_deg")
    label = f"{n_frames} frames 05-19 UTC" if n_frames else "the scene's frames"
    print(f"== sun track over {len(SUNTRACK_CONFIGS)} geometries x {len(seeds)} seeds ({label}; goals: heading and "
          "tilt 0.1 deg, z rms ~1)")
    dumped = []
    with tempfile.TemporaryDirectory() as tmp:
        if cache is not None:
            tmp = pathlib.Path(cache)
            tmp.mkdir(parents=True, exist_ok=True)
        for size in sizes:
            rows, autos = [], []
            t0 = time.perf_counter()
            for k, c in enumerate(SUNTRACK_CONFIGS):
                for seed in seeds:
                    data, _ = read_scene_dict("sun_track")
                    data["stations"][0]["camera"].update(c)
                    data["stations"][0]["sensor"]["noise_seed"] = 31 + seed
                    if n_frames:
                        step = 14 * 60 // (n_frames - 1)
                        data["time"]["times"] = [f"2026-06-21T{5 + k2 * step // 60:02d}:{k2 * step % 60:02d}:00Z"
                                                 for k2 in range(n_frames)]
                    if jitter:
                        import datetime as _dt

                        rng = np.random.default_rng(1000 * k + seed)
                        cam_d = data["stations"][0]["camera"]
                        cam_d["principal_offset_px"] = [float(v + rng.uniform(-2.0, 2.0))
                                                        for v in cam_d["principal_offset_px"]]
                        cam_d["heading_deg"] = float(cam_d["heading_deg"] + rng.uniform(-15.0, 15.0))
                        shift = _dt.timedelta(minutes=int(rng.integers(-30, 31)))
                        data["time"]["times"] = [
                            (_dt.datetime.fromisoformat(t.replace("Z", "+00:00")) + shift).strftime("%Y-%m-%dT%H:%M:%SZ")
                            for t in data["time"]["times"]]
                    n_t = len(data["time"]["times"])
                    rdir = pathlib.Path(tmp) / f"{size}_{k}_{seed}_{n_t}{'j' if jitter else ''}"
                    if not (rdir / "A" / "observation.json").exists():
                        render_scene(data, rdir, size=size, seed=seed, progress=False)
                    sdir = rdir / "A"
                    obs = json.loads((sdir / "observation.json").read_text())
                    cam = Camera.from_dict(json.loads((sdir / "truth" / "truth.json").read_text())["camera"])
                    imgs = [read_image(sdir / f["image"]) for f in obs["frames"]]
                    p, utcs = obs["position"], [f["utc"] for f in obs["frames"]]
                    cal = calibrate_sun_track(imgs, utcs, obs["lens"], p["latitude_deg"], p["longitude_deg"],
                                              p["altitude_m"], **track_options)
                    tr = dict(zip(parameter_names(cam.lens.projection), camera_to_parameters(cam)))
                    e = np.array([cal.values[n] - tr[n] for n in names])
                    e[2] = (e[2] + 180.0) % 360.0 - 180.0
                    zt, _ = cam.project(np.array([0.0, 0.0, 1.0]))
                    zen_err = float(math.hypot(*(cal.zenith_pixel - zt)))
                    dumped.append({"size": size, "geometry": k, "seed": seed, **c, "error": e.tolist(),
                                   "sigma": [cal.sigma(n) for n in names], "candidate": cal.diagnostics["candidate"],
                                   "scores": cal.diagnostics["scores"], "frames_used": cal.diagnostics["frames_used"],
                                   "image_circle": cal.diagnostics.get("image_circle"),
                                   "horizon": cal.diagnostics.get("horizon"), "rmse_px": cal.rmse_px,
                                   "zenith_error_px": zen_err})
                    rows.append((e, np.array([cal.sigma(n) for n in names]), c["fov_deg"],
                                 cal.diagnostics["candidate"] == cam.lens.projection, cal.rmse_px,
                                 zen_err, cal.diagnostics["candidate"]))
                    te, tn = tilt_vector_from_mount(cam.mount)
                    for i in (n_t // 4, n_t // 2, 3 * n_t // 4):
                        try:
                            a = auto_calibrate(imgs[i], obs["lens"], utcs[i], p["latitude_deg"], p["longitude_deg"],
                                               p["altitude_m"])
                        except Exception:  # noqa: BLE001 - a hidden or clipped sun: counted, not scored
                            continue
                        dh = (a.values["heading_deg"] - cam.mount.heading_deg + 180.0) % 360.0 - 180.0
                        dt = math.hypot(a.values["tilt_east_deg"] - te, a.values["tilt_north_deg"] - tn)
                        autos.append((dh, a.sigma("heading_deg"), dt, c["fov_deg"]))
            E = np.array([r[0] for r in rows])
            S_ = np.array([r[1] for r in rows])
            Z = E / S_
            fov = np.array([r[2] for r in rows])
            tilt = np.hypot(E[:, 3], E[:, 4])
            print(f"  {size} px ({len(rows)} tracks, {time.perf_counter() - t0:.0f} s): family "
                  f"{sum(r[3] for r in rows)}/{len(rows)}, rmse median {np.median([r[4] for r in rows]):.3f} max "
                  f"{max(r[4] for r in rows):.3f} px, "
                  f"zenith err median {np.median([r[5] for r in rows]):.3f} max {max(r[5] for r in rows):.3f} px")
            for lab, m in (("FOV 180", fov <= 180), ("FOV 190", fov > 180)):
                print(f"    {lab}: heading |err| median {np.median(np.abs(E[m, 2])):.3f} max {np.abs(E[m, 2]).max():.3f}"
                      f" deg; tilt err median {np.median(tilt[m]):.3f} max {tilt[m].max():.3f} deg")
            wrong = sorted(f"{r[6]}" for r in rows if not r[3])
            if wrong:
                print("    chosen instead of the true family: " + ", ".join(wrong))
            zg = [Z[:, 0], Z[:, 1], Z[:, 2], Z[:, 3:].ravel()]
            print("    per group (cx, cy, heading, tilt both axes): z rms " + ", ".join(
                f"{np.sqrt(np.mean(z ** 2)):.2f}" for z in zg) + "; 95 % coverage " + ", ".join(
                f"{np.mean(np.abs(z) < 1.96):.2f}" for z in zg))
            print("    z mean " + ", ".join(f"{n} {v:+.2f}" for n, v in zip(names, Z.mean(0))))
            print("    z rms  " + ", ".join(f"{n} {v:.2f}" for n, v in zip(names, np.sqrt(np.mean(Z ** 2, 0)))))
            print("    |z| < 1.96 (95 % coverage) " + ", ".join(f"{n} {v:.2f}" for n, v in
                                                           zip(names, np.mean(np.abs(Z) < 1.96, 0))))
            A = np.array(autos)
            for lab, m in (("FOV 180", A[:, 3] <= 180), ("FOV 190", A[:, 3] > 180)):
                dh = np.abs(A[m, 0])
                z = A[m, 0] / A[m, 1]
                print(f"    auto_calibrate, one frame, {lab} ({m.sum()}): heading |err| median {np.median(dh):.3f} "
                      f"P95 {np.percentile(dh, 95):.3f} deg, sigma median {np.median(A[m, 1]):.3f} deg, z rms "
                      f"{np.sqrt(np.mean(z ** 2)):.2f}; tilt err median {np.median(A[m, 2]):.3f} deg")
    if dump is not None:
        pathlib.Path(dump).write_text(json.dumps(dumped, indent=1, default=str))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rendered", action="store_true", help="also render and calibrate the built-in scenes")
    ap.add_argument("--study", action="store_true", help="score auto_calibrate on rendered study-like scenes")
    ap.add_argument("--sweeps", action="store_true", help="the long rendered sweeps (family, 30 seeds)")
    ap.add_argument("--coverage", action="store_true", help="z-scores and coverage over seeds (about 1 min)")
    ap.add_argument("--suntrack", action="store_true", help="sun-track z-scores over geometries and seeds")
    ap.add_argument("--frames", type=int, default=None, help="with --suntrack: frames from 05 to 19 UTC")
    ap.add_argument("--seeds", type=int, default=2, help="with --suntrack: noise seeds per geometry")
    ap.add_argument("--jitter", action="store_true",
                    help="with --suntrack: move principal point, heading and times per seed (independent samples)")
    ap.add_argument("--sizes", default="128,256", help="with --suntrack: image sizes, comma-separated [px]")
    ap.add_argument("--cache", default=None, help="with --suntrack: keep and reuse the renders in this directory")
    ap.add_argument("--dump", default=None, help="with --suntrack: write the per-track errors to this JSON file")
    ap.add_argument("--only", action="store_true", help="skip the analytic figures")
    a = ap.parse_args()
    if not a.only:
        circles()
        points()
        thesis_bias()
    if a.rendered:
        rendered()
    if a.study:
        study()
    if a.sweeps:
        sweeps()
    if a.coverage:
        coverage()
    if a.suntrack:
        suntrack(sizes=tuple(int(v) for v in a.sizes.split(",")), seeds=tuple(range(1, a.seeds + 1)),
                 n_frames=a.frames, cache=a.cache, dump=a.dump, jitter=a.jitter)
