"""Monte Carlo validation of the first-order uncertainty, for the four fisheye lenses.

For each lens: two cameras ``--baseline`` apart, true cloud points over the
sky; every trial draws the true mount errors (heading, tilt east/north) and
pixel noise, projects through the true cameras (allsky_core.Camera) and
estimates with the nominal ones. Prints, per lens and point, predicted/empirical
σ of east, north and cloud base, and the coverage of the 95 % intervals
(Gaussian at the estimate, and input-ellipse bounds). Also: the skewed case
(short baseline), the one-camera wind chain, and the width with independent
vs full propagation.

The lens-comparison set-up (scenes/studies/lens-comparison.toml: 180° lenses,
256 px, baseline 500 m, bases 500/1500/3000 m, points at 0/30/60° zenith)
validates the first-order propagation and the sampled one
(``chain.stereo_uncertainty(propagation="sampled" | "auto")``) on the same
trials; estimates the estimator rejects (rays meeting behind a camera) are
dropped. Then station GPS error (simulated true stations) and a polynomial lens
with its k covariance (calibration in the loop).

Measured (defaults, seed 2026; 5.5 min wall on the shared CPU, 2.5 min CPU):

* four lenses, baseline 1000 m: first order / empirical σ 0.947-1.030, coverage 0.938-0.962;
* lens-comparison set-up, 36 cases x (E, N, U), 1000 trials each:

  ============================================  ===============  =====================
  predicted / empirical                         all 36 cases     12 values at ~30 % σ
  ============================================  ===============  =====================
  first order / sample σ                        0.47 - 1.06      0.47 - 0.84
  first order / robust σ (half 68 % interval)   0.93 - 1.14      1.02 - 1.14
  sampled robust σ / robust σ                   0.91 - 1.14      0.98 - 1.04
  sampled sample σ / sample σ                   0.64 - 1.49      0.64 - 1.49
  coverage Gaussian ± 1.96 σ                    0.883 - 0.977    0.883 - 0.903
  coverage ellipse bounds                       0.935 - 0.969    0.935 - 0.955
  coverage sampled percentiles (200 / trial)    0.924 - 0.960    0.933 - 0.954
  coverage auto (records)                       0.931 - 0.969    0.937 - 0.956
  ============================================  ===============  =====================

  The sample σ of a base ∝ 1/parallax is not a stable figure where the relative σ
  is ~30 %: two Monte Carlo runs of the same distribution (sampled propagation,
  4000 draws, vs simulation, 1000 trials) differ by 0.64-1.49; the robust σ agrees
  to a few per cent;
* skewed case (baseline 150 m): first order / robust 1.127 -> sampled 1.018;
  coverage Gaussian 0.881, ellipse 0.943, sampled 0.937;
* GPS 2 m / 4 m per station: predicted / empirical 0.948-1.050, coverage 0.935-0.963
  (the GPS term adds at most 8 % to σ here: the mount errors dominate);
* polynomial lens (fit_camera n_k = 2 in the loop): predicted / empirical 0.96-1.13
  with the k covariance, 0.96-1.41 when k is dropped (f's variance then also
  carries k's, uncancelled).

Writes renders/studies/uncertainty/mc_validation.png, mc_validation_lens_comparison.png
and mc_validation.json (``--sections`` runs some parts and updates the json).

    .venv/bin/python bench/uncertainty_montecarlo.py [--trials 2000] [--sections lens,gps] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from allsky_core import Camera, Lens  # noqa: E402
from allsky_core.uncertainty import Z95, propagate_independent  # noqa: E402
from allsky_core.uncertainty import chain as ch  # noqa: E402
from allsky_core.uncertainty import montecarlo as mc  # noqa: E402

LENSES = [("equidistant", 190.0), ("equisolid", 190.0), ("orthographic", 180.0), ("stereographic", 190.0)]


def points(base, baseline):
    mid = 0.5 * baseline
    out = []
    for zen, az in ((0, 0), (30, 0), (50, 90), (60, 200), (70, 320)):
        r = base * math.tan(math.radians(zen))
        out.append([mid + r * math.sin(math.radians(az)), r * math.cos(math.radians(az)), base])
    return np.array(out)


def stereo_section(args, rng):
    rows = []
    print(f"two cameras, baseline {args.baseline:g} m, base {args.base:g} m, pixel σ {args.pixel_sigma} px, "
          f"heading σ {args.heading_sigma}°, tilt σ {args.tilt_sigma}° per component, {args.trials} trials, {args.size} px")
    print(f"{'lens':14s} {'point (E,N)':>18s}  {'ratio E':>7s} {'ratio N':>7s} {'ratio U':>7s}  "
          f"{'cov E':>5s} {'cov N':>5s} {'cov U':>5s} {'covU ell':>8s}  {'σU pred':>7s} {'σU emp':>7s} {'U/rob':>6s}")
    for proj, fov in LENSES:
        cam = Camera(Lens.from_fov(proj, fov, args.size / 2 - 1, args.size, args.size))
        rig = ch.StereoRig(cam, cam, (0, 0, 0), (args.baseline, 0, 0))
        P = points(args.base, args.baseline)
        t0 = time.perf_counter()
        v = mc.validate_stereo(rig, P, pixel_sigma_px=args.pixel_sigma, heading_sigma_deg=args.heading_sigma,
                               tilt_sigma_deg=args.tilt_sigma, n_trials=args.trials, rng=rng)
        dt = time.perf_counter() - t0
        for i, p in enumerate(P):
            r = v.sigma_ratio[i]
            cg, ce = v.coverage_gaussian[i], v.coverage_ellipse[i]
            print(f"{proj:14s} ({p[0]:7.0f},{p[1]:7.0f})  {r[0]:7.3f} {r[1]:7.3f} {r[2]:7.3f}  "
                  f"{cg[0]:5.3f} {cg[1]:5.3f} {cg[2]:5.3f} {ce[2]:8.3f}  {v.predicted_sigma_m[i, 2]:7.1f} {v.empirical_sigma_m[i, 2]:7.1f}"
                  f" {v.robust_ratio[i, 2]:6.3f}")
            rows.append({"lens": proj, "fov_deg": fov, "point_enu_m": p.tolist(), "sigma_ratio_enu": r.tolist(),
                         "robust_ratio_enu": v.robust_ratio[i].tolist(),
                         "coverage_gaussian_enu": cg.tolist(), "coverage_ellipse_enu": ce.tolist(),
                         "predicted_sigma_enu_m": v.predicted_sigma_m[i].tolist(),
                         "empirical_sigma_enu_m": v.empirical_sigma_m[i].tolist(), "bias_enu_m": v.bias_m[i].tolist()})
        print(f"  ({dt:.1f} s)")
    ratios = np.array([r["sigma_ratio_enu"] for r in rows])
    covs = np.array([r["coverage_gaussian_enu"] for r in rows])
    cove = np.array([r["coverage_ellipse_enu"] for r in rows])
    print(f"all lenses and points: σ ratio {ratios.min():.3f} .. {ratios.max():.3f}; "
          f"coverage (Gaussian) {covs.min():.3f} .. {covs.max():.3f}; (ellipse) {cove.min():.3f} .. {cove.max():.3f}")
    return rows


def lens_comparison_section(args, rng):
    """The lens-comparison study's set-up: 180° lenses, 256 px, bases 500-3000 m, baseline 500 m.

    Each case is validated twice on the same simulated trials (same seed): with
    ``propagation="sampled"`` (every trial's interval and the σ at the truth by
    sampled propagation) and ``"auto"`` (sampled only where the first-order
    relative σ of the base exceeds chain.SAMPLED_ABOVE_REL_SIGMA; what the
    records use). Ratios: predicted / empirical, the empirical σ being the sample
    σ ("std") or half the central 68 % interval ("rob") of the accepted estimates.
    """
    print("\nlens-comparison set-up (scenes/studies/lens-comparison.toml): 180° fov, 256 px, baseline 500 m; "
          f"points at 0/30/60° zenith from the midpoint; {args.trials // 2} trials, sampled propagation "
          f"{args.samples_truth} samples at the truth, {args.samples_trial} per trial")
    print(f"{'':25s} {'first order':^33s} | {'sampled':^22s} | {'auto':^13s}")
    print(f"{'lens':13s} {'base':>5s} {'zen':>3s} {'relσU':>6s} {'U/std':>6s} {'U/rob':>6s} {'covG':>6s} {'covEll':>6s} | "
          f"{'U/rob':>6s} {'U/std':>6s} {'cov %':>6s} | {'U/rob':>6s} {'cov':>6s}")
    rows = []
    for li, (proj, _) in enumerate(LENSES):
        cam = Camera(Lens.from_fov(proj, 180.0, 127.0, 256, 256))
        rig = ch.StereoRig(cam, cam, (0, 0, 0), (500.0, 0, 0))
        for hi, h in enumerate((500.0, 1500.0, 3000.0)):
            zs = (0.0, 30.0, 60.0)
            P = np.array([[250.0 + h * math.tan(math.radians(z)) * 0.5, h * math.tan(math.radians(z)) * math.sqrt(0.75), h]
                          for z in zs])
            kw = dict(pixel_sigma_px=args.pixel_sigma, heading_sigma_deg=args.heading_sigma,
                      tilt_sigma_deg=args.tilt_sigma, n_trials=args.trials // 2,
                      n_samples_truth=args.samples_truth, n_samples_trial=args.samples_trial)
            seed = [args.seed, li, hi]
            v = mc.validate_stereo(rig, P, propagation="sampled", rng=np.random.default_rng(seed), **kw)
            va = mc.validate_stereo(rig, P, propagation="auto", rng=np.random.default_rng(seed), ellipse_intervals=True, **kw)
            for i, z in enumerate(zs):
                rel = v.predicted_sigma_m[i, 2] / h
                r, rr = v.sigma_ratio[i], v.robust_ratio[i]
                sr, ss = v.propagation_robust_ratio[i], v.propagation_sample_ratio[i]
                ar = va.propagation_robust_ratio[i]
                print(f"{proj:13s} {h:5.0f} {z:3.0f} {100 * rel:5.1f}% {r[2]:6.3f} {rr[2]:6.3f} "
                      f"{v.coverage_gaussian[i, 2]:6.3f} {v.coverage_ellipse[i, 2]:6.3f} | {sr[2]:6.3f} {ss[2]:6.3f} "
                      f"{v.coverage_propagation[i, 2]:6.3f} | {ar[2]:6.3f} {va.coverage_propagation[i, 2]:6.3f}")
                rows.append({"lens": proj, "base_m": h, "zenith_deg": z, "relative_sigma_base": float(rel),
                             "n_valid": int(v.n_valid[i]),
                             "sigma_ratio_enu": r.tolist(), "robust_ratio_enu": rr.tolist(),
                             "coverage_gaussian_enu": v.coverage_gaussian[i].tolist(),
                             "coverage_ellipse_enu": v.coverage_ellipse[i].tolist(),
                             "sampled_robust_ratio_enu": sr.tolist(), "sampled_std_ratio_enu": ss.tolist(),
                             "coverage_sampled_enu": v.coverage_propagation[i].tolist(),
                             "auto_robust_ratio_enu": ar.tolist(), "coverage_auto_enu": va.coverage_propagation[i].tolist(),
                             "auto_sampled_share": float(va.sampled_share[i]),
                             "first_order_sigma_enu_m": v.predicted_sigma_m[i].tolist(),
                             "sampled_robust_sigma_enu_m": v.predicted_robust_sigma_m[i].tolist(),
                             "sampled_std_enu_m": v.predicted_sample_sigma_m[i].tolist(),
                             "empirical_std_enu_m": v.empirical_sigma_m[i].tolist(),
                             "empirical_robust_sigma_enu_m": v.empirical_robust_sigma_m[i].tolist()})

    def span(key, sel=lambda r: True):
        a = np.array([r[key] for r in rows if sel(r)])
        inside = np.mean((a >= 0.75) & (a <= 1.25)) if "ratio" in key else np.mean((a >= 0.90) & (a <= 0.98))
        return f"{a.min():.3f} .. {a.max():.3f} ({100 * inside:.0f} % of {a.size} in the goal band)"

    far = lambda r: r["relative_sigma_base"] > 0.2
    print(f"  all {len(rows)} cases, east/north/up together:")
    for lab, key in (("first order / empirical std", "sigma_ratio_enu"), ("first order / empirical robust", "robust_ratio_enu"),
                     ("sampled robust / empirical robust", "sampled_robust_ratio_enu"),
                     ("sampled std / empirical std", "sampled_std_ratio_enu"),
                     ("auto / empirical robust", "auto_robust_ratio_enu"),
                     ("coverage Gaussian ± 1.96 σ", "coverage_gaussian_enu"), ("coverage ellipse bounds", "coverage_ellipse_enu"),
                     ("coverage sampled percentiles", "coverage_sampled_enu"), ("coverage auto", "coverage_auto_enu")):
        print(f"    {lab:36s} {span(key)};  relative σ > 20 %: {span(key, far)}")
    return rows


def skewed_section(args, rng):
    print("\nskewed case: baseline 150 m, point at 45° zenith, 2500 m base, pixel noise only (1 px)")
    cam = Camera(Lens.from_fov("equidistant", 190.0, args.size / 2 - 1, args.size, args.size))
    rig = ch.StereoRig(cam, cam, (0, 0, 0), (150.0, 0, 0))
    v = mc.validate_stereo(rig, [[2575.0, 0.0, 2500.0]], pixel_sigma_px=1.0, heading_sigma_deg=0.0,
                           tilt_sigma_deg=0.0, n_trials=args.trials, rng=rng, propagation="sampled",
                           n_samples_truth=args.samples_truth, n_samples_trial=args.samples_trial)
    print(f"  σU first order {v.predicted_sigma_m[0, 2]:.0f} m, sampled robust {v.predicted_robust_sigma_m[0, 2]:.0f} m "
          f"(sample σ {v.predicted_sample_sigma_m[0, 2]:.0f} m); empirical σ {v.empirical_sigma_m[0, 2]:.0f} m, "
          f"robust {v.empirical_robust_sigma_m[0, 2]:.0f} m ({v.n_valid[0]} of {args.trials} accepted)")
    print(f"  ratio first order / std {v.sigma_ratio[0, 2]:.3f}, / robust {v.robust_ratio[0, 2]:.3f}; "
          f"sampled robust / robust {v.propagation_robust_ratio[0, 2]:.3f}, sampled std / std "
          f"{v.propagation_sample_ratio[0, 2]:.3f}")
    print(f"  coverage Gaussian {v.coverage_gaussian[0, 2]:.3f}, ellipse bounds {v.coverage_ellipse[0, 2]:.3f}, "
          f"sampled percentiles {v.coverage_propagation[0, 2]:.3f}; bias {v.bias_m[0, 2]:.0f} m")
    return {"sigma_ratio_up": float(v.sigma_ratio[0, 2]), "robust_ratio_up": float(v.robust_ratio[0, 2]),
            "sampled_robust_ratio_up": float(v.propagation_robust_ratio[0, 2]),
            "sampled_std_ratio_up": float(v.propagation_sample_ratio[0, 2]),
            "coverage_gaussian_up": float(v.coverage_gaussian[0, 2]),
            "coverage_ellipse_up": float(v.coverage_ellipse[0, 2]),
            "coverage_sampled_up": float(v.coverage_propagation[0, 2]), "bias_up_m": float(v.bias_m[0, 2])}


def gps_section(args, rng):
    """Station-position (GPS) error: simulated true stations, propagated baseline/position covariance."""
    gh, gv = args.gps_sigma
    print(f"\nstation GPS error σ {gh:g} m horizontal, {gv:g} m vertical per station (lens-comparison rig: "
          f"equidistant 180°, 256 px, baseline 500 m; pixel σ {args.pixel_sigma} px, mount as above; {args.trials // 2} trials)")
    cam = Camera(Lens.from_fov("equidistant", 180.0, 127.0, 256, 256))
    rig = ch.StereoRig(cam, cam, (0, 0, 0), (500.0, 0, 0))
    P = np.array([[250.0, 0.0, 500.0], [250.0, 0.0, 1500.0], [1116.0, 1500.0, 1500.0], [250.0, 0.0, 3000.0]])
    v = mc.validate_stereo(rig, P, pixel_sigma_px=args.pixel_sigma, heading_sigma_deg=args.heading_sigma,
                           tilt_sigma_deg=args.tilt_sigma, n_trials=args.trials // 2, rng=rng, gps_sigma_m=(gh, gv))
    cm = ch.mount_covariance(args.heading_sigma, args.tilt_sigma)
    out = []
    for i, p in enumerate(P):
        pa, pb, _ = rig.project(p[None])
        no = ch.stereo_uncertainty(rig, pa, pb, pixel_sigma_px=args.pixel_sigma, cov_cal_a=cm, cov_cal_b=cm,
                                   intervals=False).sigma[0]
        r = v.sigma_ratio[i]
        print(f"  point ({p[0]:5.0f},{p[1]:5.0f},{p[2]:5.0f}): σ with GPS {v.predicted_sigma_m[i].round(1).tolist()} m "
              f"(without {no.round(1).tolist()}); predicted/empirical E {r[0]:.3f} N {r[1]:.3f} U {r[2]:.3f}; "
              f"coverage {v.coverage_ellipse[i].round(3).tolist()}; ratio if GPS ignored U {no[2] / v.empirical_sigma_m[i, 2]:.3f}")
        out.append({"point_enu_m": p.tolist(), "predicted_sigma_enu_m": v.predicted_sigma_m[i].tolist(),
                    "predicted_sigma_without_gps_enu_m": no.tolist(), "sigma_ratio_enu": r.tolist(),
                    "coverage_ellipse_enu": v.coverage_ellipse[i].tolist(),
                    "coverage_gaussian_enu": v.coverage_gaussian[i].tolist()})
    return out


def polynomial_section(args, rng):
    """Polynomial (Kannala-Brandt) lens: calibration with k in the loop, σ with and without the k covariance."""
    from allsky_core.calibration.model import fit_camera
    from allsky_core.calibration.result import Calibration
    from allsky_core.camera import enu_from_zenith_azimuth

    n_ctrl, n = 25, args.calibration_trials
    k_true = (-0.05, 0.004)
    cam = Camera(Lens.from_fov("polynomial", 180.0, 127.0, 256, 256, k=k_true))
    print(f"\npolynomial lens k = {k_true}, 180°, 256 px, baseline 500 m: each trial fits both cameras "
          f"(fit_camera, n_k = 2) to {n_ctrl} control directions (pixel σ {args.pixel_sigma} px) and triangulates; {n} trials")
    pos = [np.zeros(3), np.array([500.0, 0.0, 0.0])]
    P = np.array([[250.0, 0.0, 1500.0], [1116.0, 1500.0, 1500.0], [-1400.0, 900.0, 1000.0]])
    est, sig_k, sig_nok = [], [], []
    for t in range(n):
        cals = []
        for _ in range(2):
            d = enu_from_zenith_azimuth(np.radians(rng.uniform(3, 88, n_ctrl)), np.radians(rng.uniform(0, 360, n_ctrl)))
            pix = cam.project(d)[0] + rng.normal(0, args.pixel_sigma, (n_ctrl, 2))
            f = fit_camera(d, pix, "polynomial", 256, 256, 180.0, n_k=2, reject_outliers=False)
            cals.append(Calibration(f.camera, "fit", f.parameter_names, f.parameters, f.covariance))
        obs = [cam.project(P - o)[0] + rng.normal(0, args.pixel_sigma, (len(P), 2)) for o in pos]
        rig = ch.StereoRig(cals[0], cals[1], tuple(pos[0]), tuple(pos[1]))
        rk = ch.stereo_uncertainty(rig, obs[0], obs[1], pixel_sigma_px=args.pixel_sigma,
                                   cov_cal_a=ch.calibration_covariance(cals[0], include_k=True),
                                   cov_cal_b=ch.calibration_covariance(cals[1], include_k=True), intervals=False)
        r0 = ch.stereo_uncertainty(rig, obs[0], obs[1], pixel_sigma_px=args.pixel_sigma,
                                   cov_cal_a=ch.calibration_covariance(cals[0]),
                                   cov_cal_b=ch.calibration_covariance(cals[1]), intervals=False)
        est.append(rk.value)
        sig_k.append(rk.sigma)
        sig_nok.append(r0.sigma)
    est, sig_k, sig_nok = np.array(est), np.array(sig_k), np.array(sig_nok)
    emp = est.std(axis=0, ddof=1)
    out = []
    for i, p in enumerate(P):
        rk, r0 = sig_k[:, i].mean(axis=0) / emp[i], sig_nok[:, i].mean(axis=0) / emp[i]
        cov = np.mean(np.abs(est[:, i] - p) <= Z95 * sig_k[:, i], axis=0)
        print(f"  point ({p[0]:5.0f},{p[1]:5.0f},{p[2]:5.0f}): predicted/empirical with k E {rk[0]:.3f} N {rk[1]:.3f} "
              f"U {rk[2]:.3f} (k ignored: {r0[0]:.3f} {r0[1]:.3f} {r0[2]:.3f}); coverage {cov.round(3).tolist()}; "
              f"σU {sig_k[:, i, 2].mean():.1f} m, emp {emp[i, 2]:.1f} m")
        out.append({"point_enu_m": p.tolist(), "sigma_ratio_enu": rk.tolist(), "sigma_ratio_without_k_enu": r0.tolist(),
                    "coverage_gaussian_enu": cov.tolist(), "empirical_sigma_enu_m": emp[i].tolist()})
    return out


def wind_section(args, rng):
    print("\none camera with wind (10 m/s from 270°, σ 1 m/s and 5°; dt 60 s; pixel σ, heading, tilt as above)")
    out = []
    for proj, fov in LENSES:
        cam = Camera(Lens.from_fov(proj, fov, args.size / 2 - 1, args.size, args.size))
        P = np.array([400.0, 600.0, args.base])
        disp = np.array([600.0, 0.0, 0.0])
        p1 = cam.project(P[None])[0]
        p2 = cam.project((P + disp)[None])[0]
        covc = ch.mount_covariance(args.heading_sigma, args.tilt_sigma)
        pred = ch.wind_uncertainty(cam, p1, p2, 10.0, 270.0, 60.0, pixel_sigma_px=args.pixel_sigma,
                                   wind_speed_sigma_mps=1.0, wind_direction_sigma_deg=5.0, cov_cal=covc, intervals=False)
        n = args.trials
        q = np.tile(ch.camera_params(cam), (n, 1))
        q[:, 3] += rng.normal(0, args.heading_sigma, n)
        q[:, 4:6] += rng.normal(0, args.tilt_sigma, (n, 2))
        pix1 = np.stack([ch.camera_with_params(cam, qi).project(P[None])[0][0] for qi in q])
        pix2 = np.stack([ch.camera_with_params(cam, qi).project((P + disp)[None])[0][0] for qi in q])
        pix1 += rng.normal(0, args.pixel_sigma, pix1.shape)
        pix2 += rng.normal(0, args.pixel_sigma, pix2.shape)
        ws = 10.0 + rng.normal(0, 1.0, n)
        wd = 270.0 + rng.normal(0, 5.0, n)
        # the estimator believes the nominal wind; the truth moved the cloud by 600 m east: sample the belief's error
        x = np.hstack([pix1, pix2, ws[:, None], wd[:, None], np.tile(ch.camera_params(cam), (n, 1))])
        est = ch.wind_points(cam, x, 60.0)
        ok = np.all(np.isfinite(est), axis=1)
        emp = est[ok].std(axis=0, ddof=1)
        res = ch.wind_uncertainty(cam, pix1[ok], pix2[ok], 10.0, 270.0, 60.0, pixel_sigma_px=args.pixel_sigma,
                                  wind_speed_sigma_mps=1.0, wind_direction_sigma_deg=5.0, cov_cal=covc, intervals=False)
        cover = np.mean(np.abs(est[ok] - P) <= Z95 * res.sigma, axis=0)
        ratio = pred.sigma[0] / emp
        print(f"  {proj:14s} σ ratio E {ratio[0]:.3f} N {ratio[1]:.3f} U {ratio[2]:.3f}; coverage {cover.round(3).tolist()}; "
              f"σU pred {pred.sigma[0, 2]:.0f} m")
        out.append({"lens": proj, "sigma_ratio_enu": ratio.tolist(), "coverage_enu": cover.tolist(),
                    "predicted_sigma_enu_m": pred.sigma[0].tolist()})
    return out


def width_section(args, rng):
    print("\nwidth of a cloud (edges at E = -400 and +400 m, base known to 5 %), independent vs full propagation")
    cam = Camera(Lens.from_fov("equidistant", 190.0, args.size / 2 - 1, args.size, args.size))
    h, sh = args.base, 0.05 * args.base
    pix = cam.project(np.array([[-400.0, 300.0, h], [400.0, 300.0, h]]))[0]
    full = ch.width_uncertainty(cam, pix[:1], pix[1:], h, height_sigma_m=sh, pixel_sigma_px=args.pixel_sigma)
    # the thesis's way: σ of each edge's (E, N) on its own, then eq. 1.25 on w = |P1 - P2|
    pos = ch.position_uncertainty(cam, pix, h, height_sigma_m=sh, pixel_sigma_px=args.pixel_sigma)
    x = np.concatenate([pos.value[0], pos.value[1]])
    s = np.concatenate([pos.sigma[0], pos.sigma[1]])
    ind = propagate_independent(lambda v: np.array([math.hypot(v[0] - v[2], v[1] - v[3])]), x, s)
    n = args.trials
    X = np.hstack([pix[:1], pix[1:], [[h]], ch.camera_params(cam)[None]]).repeat(n, axis=0)
    X[:, :4] += rng.normal(0, args.pixel_sigma, (n, 4))
    X[:, 4] += rng.normal(0, sh, n)
    emp = ch.width_at_altitude(cam, X)[:, 0].std(ddof=1)
    print(f"  σw full {full.sigma[0, 0]:.1f} m, independent edges {ind.sigma[0]:.1f} m, Monte Carlo {emp:.1f} m")
    return {"sigma_full_m": float(full.sigma[0, 0]), "sigma_independent_m": float(ind.sigma[0]), "sigma_mc_m": float(emp)}


def calibration_section(args, rng):
    """calibration -> zenith map -> cloud base with the calibration estimator itself (fit_camera) in the loop."""
    from allsky_core.calibration.model import fit_camera
    from allsky_core.calibration.result import Calibration
    from allsky_core.camera import enu_from_zenith_azimuth

    n_ctrl, n = 30, args.calibration_trials
    print(f"\ncalibration in the loop: each trial fits both cameras to {n_ctrl} control directions "
          f"(pixel σ {args.pixel_sigma} px) with allsky_core.calibration.model.fit_camera, then triangulates; "
          f"{n} trials")
    out = []
    P = np.array([700.0, 900.0, args.base])
    for proj, fov in LENSES:
        cam = Camera(Lens.from_fov(proj, fov, args.size / 2 - 1, args.size, args.size))
        trues = [ch.camera_with_params(cam, ch.camera_params(cam) + [1.5, -1.0, 0.8, 12.0, 0.6, -0.4]),
                 ch.camera_with_params(cam, ch.camera_params(cam) + [-0.7, 1.2, -0.5, -7.0, -0.3, 0.5])]
        pos = [np.zeros(3), np.array([args.baseline, 0.0, 0.0])]
        est, sig, inside = [], [], []
        pred = None
        for t in range(n):
            cals = []
            for tc in trues:
                d = enu_from_zenith_azimuth(np.radians(rng.uniform(3, 85, n_ctrl)), np.radians(rng.uniform(0, 360, n_ctrl)))
                pix = tc.project(d)[0] + rng.normal(0, args.pixel_sigma, (n_ctrl, 2))
                f = fit_camera(d, pix, proj, args.size, args.size, fov, reject_outliers=False)
                cals.append(Calibration(f.camera, "fit", f.parameter_names, f.parameters, f.covariance))
            obs = [tc.project((P - o)[None])[0] + rng.normal(0, args.pixel_sigma, (1, 2)) for tc, o in zip(trues, pos)]
            rig = ch.StereoRig(cals[0], cals[1], tuple(pos[0]), tuple(pos[1]))
            r = ch.stereo_uncertainty(rig, obs[0], obs[1], pixel_sigma_px=args.pixel_sigma,
                                      cov_cal_a=ch.calibration_covariance(cals[0]),
                                      cov_cal_b=ch.calibration_covariance(cals[1]), intervals=False)
            est.append(r.value[0])
            sig.append(r.sigma[0])
            if pred is None:
                pred = r.sigma[0]
        est, sig = np.array(est), np.array(sig)
        emp = est.std(axis=0, ddof=1)
        ratio = sig.mean(axis=0) / emp
        cover = np.mean(np.abs(est - P) <= Z95 * sig, axis=0)
        bias = est.mean(axis=0) - P
        print(f"  {proj:14s} σ ratio E {ratio[0]:.3f} N {ratio[1]:.3f} U {ratio[2]:.3f}; coverage {cover.round(3).tolist()}; "
              f"σU pred {sig[:, 2].mean():.1f} m, emp {emp[2]:.1f} m, bias U {bias[2]:.1f} m")
        out.append({"lens": proj, "sigma_ratio_enu": ratio.tolist(), "coverage_enu": cover.tolist(),
                    "predicted_sigma_enu_m": sig.mean(axis=0).tolist(), "empirical_sigma_enu_m": emp.tolist(),
                    "bias_enu_m": bias.tolist()})
    return out


def figure(rows, out):
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=90)
    marks = {"equidistant": "o", "equisolid": "s", "orthographic": "^", "stereographic": "D"}
    for lens, m in marks.items():
        rr = [r for r in rows if r["lens"] == lens]
        zen = [math.degrees(math.atan2(math.hypot(r["point_enu_m"][0] - rows[0]["point_enu_m"][0], r["point_enu_m"][1]),
                                       r["point_enu_m"][2])) for r in rr]
        for k, c in ((0, "C0"), (1, "C1"), (2, "C2")):
            axes[0].plot(zen, [r["sigma_ratio_enu"][k] for r in rr], m, color=c, ms=5, mfc="none")
            axes[1].plot(zen, [r["coverage_gaussian_enu"][k] for r in rr], m, color=c, ms=5, mfc="none")
    for ax, (lo, hi), lab in ((axes[0], (0.75, 1.25), "predicted σ / empirical σ"), (axes[1], (0.90, 0.98), "95 % interval coverage")):
        ax.axhspan(lo, hi, color="0.9")
        ax.set_xlabel("zenith angle of the point from the midpoint [deg]")
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylim(0.6, 1.4)
    axes[1].set_ylim(0.85, 1.0)
    from matplotlib.lines import Line2D
    h = [Line2D([], [], color=c, ls="", marker="o", mfc="none", label=l) for c, l in (("C0", "east"), ("C1", "north"), ("C2", "cloud base"))]
    h += [Line2D([], [], color="k", ls="", marker=m, mfc="none", label=l) for l, m in marks.items()]
    axes[0].legend(handles=h, fontsize=7, ncol=2)
    axes[0].set_title("Monte Carlo check of first-order σ (pixel + mounting)", fontsize=9)
    axes[1].set_title("coverage of estimate ± 1.96 σ (σ at the estimate)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "mc_validation.png")
    plt.close(fig)


def figure_lens(rows, out):
    """Predicted / empirical σ of the cloud base and coverage in the lens-comparison set-up, per case."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), dpi=90)
    lab = [f"{r['lens'][:5]} {r['base_m'] / 1000:g}k {r['zenith_deg']:.0f}°" for r in rows]
    x = np.arange(len(rows))
    for key, m, c, name in (("sigma_ratio_enu", "x", "0.5", "first order / sample σ"),
                            ("robust_ratio_enu", "o", "C0", "first order / robust σ"),
                            ("sampled_robust_ratio_enu", "s", "C3", "sampled robust / robust σ"),
                            ("sampled_std_ratio_enu", "^", "C2", "sampled σ / sample σ")):
        axes[0].plot(x, [r[key][2] for r in rows], m, color=c, mfc="none", ms=5, label=name)
    for key, m, c, name in (("coverage_gaussian_enu", "x", "0.5", "Gaussian ± 1.96 σ"),
                            ("coverage_ellipse_enu", "o", "C0", "ellipse bounds"),
                            ("coverage_sampled_enu", "s", "C3", "sampled percentiles")):
        axes[1].plot(x, [r[key][2] for r in rows], m, color=c, mfc="none", ms=5, label=name)
    for ax, (lo, hi), yl in ((axes[0], (0.75, 1.25), "predicted / empirical σ of the base"),
                             (axes[1], (0.90, 0.98), "coverage of the 95 % interval (base)")):
        ax.axhspan(lo, hi, color="0.9")
        ax.set_xticks(x)
        ax.set_xticklabels(lab, rotation=90, fontsize=5)
        ax.set_ylabel(yl)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_title("lens-comparison set-up: baseline 500 m, pixel 0.5 px, heading 1°, tilt 0.5°", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "mc_validation_lens_comparison.png")
    plt.close(fig)


SECTIONS = ("stereo", "lens", "skewed", "wind", "width", "calibration", "gps", "polynomial")


SECTION_FUNCS = [("stereo", "stereo", stereo_section), ("lens", "lens_comparison", lens_comparison_section),
                 ("skewed", "skewed", skewed_section), ("wind", "wind", wind_section), ("width", "width", width_section),
                 ("calibration", "calibration_in_the_loop", calibration_section), ("gps", "gps", gps_section),
                 ("polynomial", "polynomial_in_the_loop", polynomial_section)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=2000)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--baseline", type=float, default=1000.0)
    ap.add_argument("--base", type=float, default=1500.0)
    ap.add_argument("--pixel-sigma", type=float, default=0.5)
    ap.add_argument("--heading-sigma", type=float, default=1.0)
    ap.add_argument("--tilt-sigma", type=float, default=0.5)
    ap.add_argument("--calibration-trials", type=int, default=200)
    ap.add_argument("--samples-truth", type=int, default=4000, help="sampled propagation at the true point")
    ap.add_argument("--samples-trial", type=int, default=200, help="sampled propagation at each trial's estimate")
    ap.add_argument("--gps-sigma", type=float, nargs=2, default=(2.0, 4.0), metavar=("H", "V"),
                    help="station GPS error 1σ, horizontal per component and vertical [m]")
    ap.add_argument("--sections", default="stereo,lens,skewed,wind,width,calibration,gps,polynomial")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--out", default="renders/studies/uncertainty")
    a = ap.parse_args(argv)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(a.seed)
    want = set(a.sections.split(","))
    path = out / "mc_validation.json"
    doc = json.loads(path.read_text()) if path.exists() and want != set(SECTIONS) else {}
    doc["settings"] = vars(a)
    t0 = time.perf_counter()
    for name, key, fn in SECTION_FUNCS:
        if name in want:
            t = time.perf_counter()
            doc[key] = fn(a, rng)
            print(f"  [{name}: {time.perf_counter() - t:.0f} s]")
    if "stereo" in want:
        figure(doc["stereo"], out)
    if "lens" in want:
        figure_lens(doc["lens_comparison"], out)
    path.write_text(json.dumps(doc, indent=1))
    print(f"\nwrote {out / 'mc_validation.json'} (+ figures), {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
