"""Monte Carlo validation of the first-order uncertainty, for the four fisheye lenses.

For each lens: two cameras ``--baseline`` apart, true cloud points over the
sky; every trial draws the true mount errors (heading, tilt east/north) and
pixel noise, projects through the true cameras (allsky_core.Camera) and
estimates with the nominal ones. Prints, per lens and point, predicted/empirical
σ of east, north and cloud base, and the coverage of the 95 % intervals
(Gaussian at the estimate, and input-ellipse bounds). Also: the skewed case
(short baseline), the one-camera wind chain, and the width with independent
vs full propagation.

Writes renders/studies/uncertainty/mc_validation.png and mc_validation.json.

    .venv/bin/python bench/uncertainty_montecarlo.py [--trials 2000] [--out DIR]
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
          f"{'cov E':>5s} {'cov N':>5s} {'cov U':>5s} {'covU ell':>8s}  {'σU pred':>7s} {'σU emp':>7s}")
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
                  f"{cg[0]:5.3f} {cg[1]:5.3f} {cg[2]:5.3f} {ce[2]:8.3f}  {v.predicted_sigma_m[i, 2]:7.1f} {v.empirical_sigma_m[i, 2]:7.1f}")
            rows.append({"lens": proj, "fov_deg": fov, "point_enu_m": p.tolist(), "sigma_ratio_enu": r.tolist(),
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
    """The lens-comparison study's set-up: 180° lenses, 256 px, bases 500-3000 m, baseline 500 m."""
    print("\nlens-comparison set-up (scenes/studies/lens-comparison.toml): 180° fov, 256 px, baseline 500 m; "
          "points at 0/30/60° zenith from the midpoint")
    print(f"{'lens':14s} {'base':>5s} {'zen':>4s} {'rel σU':>7s} {'ratio E':>7s} {'ratio N':>7s} {'ratio U':>7s} "
          f"{'cov U':>6s} {'covU ell':>8s}")
    rows = []
    for proj, _ in LENSES:
        cam = Camera(Lens.from_fov(proj, 180.0, 127.0, 256, 256))
        rig = ch.StereoRig(cam, cam, (0, 0, 0), (500.0, 0, 0))
        for h in (500.0, 1500.0, 3000.0):
            zs = (0.0, 30.0, 60.0)
            P = np.array([[250.0 + h * math.tan(math.radians(z)) * 0.5, h * math.tan(math.radians(z)) * math.sqrt(0.75), h]
                          for z in zs])
            v = mc.validate_stereo(rig, P, pixel_sigma_px=args.pixel_sigma, heading_sigma_deg=args.heading_sigma,
                                   tilt_sigma_deg=args.tilt_sigma, n_trials=args.trials // 2, rng=rng)
            for i, z in enumerate(zs):
                rel = v.predicted_sigma_m[i, 2] / h
                r = v.sigma_ratio[i]
                print(f"{proj:14s} {h:5.0f} {z:4.0f} {100 * rel:6.1f}% {r[0]:7.3f} {r[1]:7.3f} {r[2]:7.3f} "
                      f"{v.coverage_gaussian[i, 2]:6.3f} {v.coverage_ellipse[i, 2]:8.3f}")
                rows.append({"lens": proj, "base_m": h, "zenith_deg": z, "relative_sigma_base": float(rel),
                             "sigma_ratio_enu": r.tolist(), "coverage_gaussian_enu": v.coverage_gaussian[i].tolist(),
                             "coverage_ellipse_enu": v.coverage_ellipse[i].tolist()})
    ok = [r for r in rows if r["relative_sigma_base"] <= 0.2]
    bad = [r for r in rows if r["relative_sigma_base"] > 0.2]
    if ok:
        rr = np.array([r["sigma_ratio_enu"] for r in ok])
        print(f"  predicted relative σ_base <= 20 % ({len(ok)} cases): σ ratio {rr.min():.3f} .. {rr.max():.3f}")
    for r in bad:
        print(f"  first-order breaks down: {r['lens']} base {r['base_m']:.0f} m at {r['zenith_deg']:.0f}° "
              f"(relative σ {100 * r['relative_sigma_base']:.0f} %): σ ratio U {r['sigma_ratio_enu'][2]:.2f}, "
              f"coverage Gaussian {r['coverage_gaussian_enu'][2]:.3f}, ellipse {r['coverage_ellipse_enu'][2]:.3f}")
    return rows


def skewed_section(args, rng):
    print("\nskewed case: baseline 150 m, point at 45° zenith, 2500 m base, pixel noise only (1 px)")
    cam = Camera(Lens.from_fov("equidistant", 190.0, args.size / 2 - 1, args.size, args.size))
    rig = ch.StereoRig(cam, cam, (0, 0, 0), (150.0, 0, 0))
    v = mc.validate_stereo(rig, [[2575.0, 0.0, 2500.0]], pixel_sigma_px=1.0, heading_sigma_deg=0.0,
                           tilt_sigma_deg=0.0, n_trials=args.trials, rng=rng)
    print(f"  σU predicted {v.predicted_sigma_m[0, 2]:.0f} m, empirical {v.empirical_sigma_m[0, 2]:.0f} m "
          f"(ratio {v.sigma_ratio[0, 2]:.3f}); coverage Gaussian {v.coverage_gaussian[0, 2]:.3f}, "
          f"ellipse bounds {v.coverage_ellipse[0, 2]:.3f}; bias {v.bias_m[0, 2]:.0f} m")
    return {"sigma_ratio_up": float(v.sigma_ratio[0, 2]), "coverage_gaussian_up": float(v.coverage_gaussian[0, 2]),
            "coverage_ellipse_up": float(v.coverage_ellipse[0, 2]), "bias_up_m": float(v.bias_m[0, 2])}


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
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--out", default="renders/studies/uncertainty")
    a = ap.parse_args(argv)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(a.seed)
    rows = stereo_section(a, rng)
    doc = {"settings": vars(a), "stereo": rows, "lens_comparison": lens_comparison_section(a, rng),
           "skewed": skewed_section(a, rng), "wind": wind_section(a, rng),
           "width": width_section(a, rng), "calibration_in_the_loop": calibration_section(a, rng)}
    figure(rows, out)
    (out / "mc_validation.json").write_text(json.dumps(doc, indent=1))
    print(f"\nwrote {out / 'mc_validation.png'} and {out / 'mc_validation.json'}")


if __name__ == "__main__":
    main()
