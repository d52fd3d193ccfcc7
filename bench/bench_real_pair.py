"""The field pipeline on the real WAHRSIS pair, per exposure choice: what a field team would read.

For each choice of frame image (the low, med or high member of each bracket, or the Mertens
fusion) the pair is ingested, estimated and summarised: each station's heading (sun, and joined
with the partner fit where used) with sigma, the relative heading, the cloud fraction of every
segmentation, the scene cloud base of every two-camera method and the cloud tops, each with
its sigma and 95 % interval. There is no truth for this moment; the figures show whether the
methods agree with one another and across exposures.

    python bench/bench_real_pair.py [--images DIR] [--out DIR] [--json OUT]
    python bench/bench_real_pair.py --partner [--fit keypoints|outlines] [--dof 1|3] [--starts -4,0,4] [--images DIR]
    python bench/bench_real_pair.py --pair-heading [--images DIR]

``--partner`` runs only the partner fit of wahrsis4 against wahrsis3 on each exposure (both
calibrated from the sun on their medium exposure) and prints the relative heading with its
sigma and its parts (statistical, fixed point, starts), each start's rounds, and the pairwise
consistency of the exposures (difference over the combined sigma).

``--images`` defaults to ``../shared/real/wahrsis`` (full size) when present, else the 8x
downscaled copies in ``tests/data/wahrsis``.
"""

from __future__ import annotations

import argparse
import copy
import json
import pathlib
import sys
import tempfile
import time
import tomllib

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

CHOICES = ("low", "med", "high", "mertens")


def _campaign(tmp: pathlib.Path, choice: str) -> pathlib.Path:
    import tomli_w

    camp = copy.deepcopy(tomllib.loads((REPO / "scenes" / "campaigns" / "wahrsis.toml").read_text()))
    if choice == "mertens":
        camp["fuse"] = "mertens"
    else:
        camp["fuse"] = "none"
        camp["default_exposure"] = choice
    path = tmp / f"wahrsis-{choice}.toml"
    path.write_bytes(tomli_w.dumps(camp).encode())
    return path


def summary(doc: dict) -> dict:
    out = {"headings": [], "cloud_fraction": {}, "bases": [], "cloud_bases": [], "tops": []}
    for r in doc["records"]:
        d = r.get("diagnostics") or {}
        if r["estimator"] == "calibration" and r["quantity"] == "heading_deg":
            out["headings"].append({"station": r["station"], "method": r["method"], "status": r["status"],
                                    "estimate": r.get("estimate"), "sigma": r.get("sigma"),
                                    "source": d.get("heading_source"), "reason": r.get("reason") or d.get("reason"),
                                    "relative_deg": d.get("relative_heading_deg"),
                                    "sigma_relative_deg": d.get("sigma_relative_deg")})
        elif r["estimator"] == "cloudiness" and r["status"] == "ok" and r["quantity"] == "cloud_fraction" \
                and d.get("definition", r.get("definition")) in (None, "solid_angle"):
            out["cloud_fraction"].setdefault(r["method"], {})[r["station"]] = r["estimate"]
        elif r["estimator"].startswith("cloud_base") and r.get("cloud") == "scene":
            out["bases"].append({"method": r["method"], "status": r["status"], "estimate": r.get("estimate"),
                                 "sigma": r.get("sigma"), "ci95": r.get("ci95"), "reason": r.get("reason")})
        elif r["estimator"].startswith("cloud_base") and r["status"] == "ok" and r.get("cloud") not in (None, "scene"):
            out["cloud_bases"].append({"method": r["method"], "cloud": r.get("cloud"), "estimate": r.get("estimate"),
                                       "sigma": r.get("sigma"), "integrity": r.get("integrity"),
                                       "n_points": d.get("n_points"), "coarse_peak_m": d.get("coarse_peak_m"),
                                       "at_sweep_limit": d.get("at_sweep_limit")})
        elif r["estimator"] == "cloud_top":
            out["tops"].append({"method": r["method"], "cloud": r.get("cloud"), "status": r["status"],
                                "estimate": r.get("estimate"), "sigma": r.get("sigma"), "reason": r.get("reason"),
                                "integrity": r.get("integrity"), "base_m": d.get("cloud_base_altitude_m")})
    return out


def partner(images: pathlib.Path, starts, segmentation: str, binning: int = 1, fit: str = "outlines",
            dof: int = 3, threshold_px: float | None = None) -> dict:
    """The partner fit's relative heading (wahrsis4 - wahrsis3) on each exposure [deg]."""
    import math

    from allsky_core.calibration import auto_calibrate
    from allsky_core.calibration.relative import heading_from_partner
    from allsky_core.calibration.relative_keypoints import heading_from_keypoints
    from allsky_core.io import read_image

    camp = tomllib.loads((REPO / "scenes" / "campaigns" / "wahrsis.toml").read_text())
    s3, s4 = camp["stations"]
    lat, lon, alt = s3["latitude_deg"], s3["longitude_deg"], s3["altitude_m"]
    import pymap3d

    o = s4["offset"]
    p4 = tuple(float(v) for v in pymap3d.enu2geodetic(o["east_m"], o["north_m"], o["up_m"], lat, lon, alt))
    pos = {"wahrsis3": (lat, lon, alt), "wahrsis4": p4}
    utc = "2015-10-29T04:58:01Z"

    from allsky_core.pipeline.working import bin_image

    cache = {}

    def img(cam, e):
        if (cam, e) not in cache:
            im = read_image(images / cam / f"2015-10-29-12-58-01-{cam}-{e}.jpg")
            cache[cam, e] = bin_image(im, binning) if binning > 1 else im
        return cache[cam, e]

    cals = {}
    for cam in ("wahrsis3", "wahrsis4"):
        im = img(cam, "med")
        spec = {"projection": "equisolid", "fov_deg": 180.0, "width": im.shape[1], "height": im.shape[0]}
        cals[cam] = auto_calibrate(im, spec, utc, *pos[cam], require_heading=False)
        print(f"{cam}: sun heading {cals[cam].camera.mount.heading_deg:.2f} +- {cals[cam].sigma('heading_deg'):.2f} deg")
    h3, h4 = (cals[c].camera.mount.heading_deg for c in ("wahrsis3", "wahrsis4"))
    out = {}
    for e in ("low", "med", "high"):
        t0 = time.process_time()
        args = (img("wahrsis4", e), cals["wahrsis4"], img("wahrsis3", e), cals["wahrsis3"], pos["wahrsis4"],
                pos["wahrsis3"])
        kw = dict(segmentation=segmentation, utc=utc, partner_heading_sigma_deg=0.0, partner_name="wahrsis3")
        try:
            if fit == "keypoints":
                r = heading_from_keypoints(*args, **kw, dof=dof, **({} if threshold_px is None else
                                                                    {"epipolar_threshold_px": threshold_px}))
            else:
                r = heading_from_partner(*args, **kw, starts_deg=starts)
        except Exception as exc:  # noqa: BLE001 - a bench reports every failure and goes on
            print(f"  {e}: failed: {exc}")
            continue
        d = r.diagnostics
        rel = h4 + r.turn_deg - h3
        if fit == "keypoints":
            out[e] = {"relative_deg": rel, "sigma_deg": r.sigma_turn_deg, "n_inliers": d["n_inliers"],
                      "n_matches": d["n_matches"], "n_blocks": d["n_blocks"],
                      "sigma_least_squares_deg": d["sigma_least_squares_deg"],
                      "sigma_jackknife_deg": d["sigma_jackknife_deg"], "sigma_model_deg": d["sigma_model_deg"],
                      "relative_3dof_deg": h4 + d["turn_3dof_deg"] - h3, "relative_tilt_deg": d["relative_tilt_deg"],
                      "rounds": d["rounds"], "cpu_s": time.process_time() - t0}
            print(f"  {e:4s}: relative heading {rel:6.2f} +- {r.sigma_turn_deg:.2f} deg ({d['n_inliers']} of "
                  f"{d['n_matches']} matches in {d['n_blocks']} blocks; least squares "
                  f"{d['sigma_least_squares_deg']:.2f}, jackknife {d['sigma_jackknife_deg']:.2f}, model "
                  f"{d['sigma_model_deg']:.2f}; 3 DOF {h4 + d['turn_3dof_deg'] - h3:.2f}, relative tilt "
                  f"{d['relative_tilt_deg'][0]:+.2f} {d['relative_tilt_deg'][1]:+.2f}; {out[e]['cpu_s']:.0f} s CPU)")
            continue
        out[e] = {"relative_deg": rel, "sigma_deg": r.sigma_turn_deg, "converged": d["converged"],
                  "sigma_statistical_deg": d["sigma_statistical_deg"],
                  "sigma_fixed_point_deg": d["sigma_fixed_point_deg"], "sigma_starts_deg": d["sigma_starts_deg"],
                  "starts": d["starts"], "cpu_s": time.process_time() - t0}
        print(f"  {e:4s}: relative heading {rel:6.2f} +- {r.sigma_turn_deg:.2f} deg (statistical "
              f"{d['sigma_statistical_deg']:.2f}, fixed point {d['sigma_fixed_point_deg']:.2f}, starts "
              f"{d['sigma_starts_deg']:.2f}; converged {d['converged']}; {out[e]['cpu_s']:.0f} s CPU)")
        for st in d["starts"]:
            print(f"        start {st['start_deg']:+.1f}: turn {st['turn_deg']:+.2f} ({st['n_inliers']} inliers), rounds "
                  + " ".join(f"{x['start_deg']:+.2f}>{x['turn_deg']:+.2f}" for x in st["rounds"]))
    keys = list(out)
    for i, a in enumerate(keys):
        for b in keys[i + 1:]:
            z = (out[a]["relative_deg"] - out[b]["relative_deg"]) / math.hypot(out[a]["sigma_deg"], out[b]["sigma_deg"])
            print(f"  {a} - {b}: {out[a]['relative_deg'] - out[b]['relative_deg']:+.2f} deg, z = {z:+.2f}")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    full = REPO / ".." / "shared" / "real" / "wahrsis"
    p.add_argument("--images", default=str(full if (full / "wahrsis3").is_dir() else REPO / "tests" / "data" / "wahrsis"))
    p.add_argument("--choices", default=",".join(CHOICES))
    p.add_argument("--json", help="write the summaries as JSON")
    p.add_argument("--partner", action="store_true", help="only the partner fit's relative heading per exposure")
    p.add_argument("--starts", default="-4,0,4", help="--partner: starting turns of the search [deg]")
    p.add_argument("--segmentation", default="clear_sky_colour", help="--partner: cloud segmentation")
    p.add_argument("--bin", type=int, default=1, help="--partner: bin the images by this factor first (the "
                   "pipeline's working resolution bins the full-size pair by 3)")
    p.add_argument("--fit", choices=("outlines", "keypoints"), default="keypoints",
                   help="--partner: keypoints on the sky plane (heading_from_keypoints, default) or the "
                        "outline fit (heading_from_partner)")
    p.add_argument("--dof", type=int, default=3, help="--partner --fit keypoints: 3 (default) or 1")
    p.add_argument("--threshold-px", type=float, help="--partner --fit keypoints: epipolar inlier threshold [px] "
                   "(default the fit's)")
    p.add_argument("--pair-heading", action="store_true",
                   help="estimate with --pair-heading (the sun headings joined with the relative heading)")
    args = p.parse_args(argv)
    if args.partner:
        res = partner(pathlib.Path(args.images), tuple(float(x) for x in args.starts.split(",")), args.segmentation,
                      args.bin, args.fit, args.dof, args.threshold_px)
        if args.json:
            pathlib.Path(args.json).write_text(json.dumps(res, indent=1, default=str))
        return 0
    from synth.cli import main as cli

    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        for choice in args.choices.split(","):
            out = tmp / choice
            t0 = time.perf_counter()
            if cli(["ingest", str(_campaign(tmp, choice)), "--images", args.images, "--out", str(out), "--no-progress"]):
                print(f"{choice}: ingest failed")
                continue
            rc = cli(["estimate", str(out), "--no-progress"] + (["--pair-heading"] if args.pair_heading else []))
            doc = json.loads((out / "estimates.json").read_text())
            results[choice] = {"exit": rc, "seconds": time.perf_counter() - t0, **summary(doc)}
    for choice, s in results.items():
        print(f"\n== {choice} (exit {s['exit']}, {s['seconds']:.0f} s)")
        for h in s["headings"]:
            rel = "" if h["relative_deg"] is None else f"  relative {h['relative_deg']:.2f} +- {h['sigma_relative_deg']:.2f}"
            val = "-" if h["estimate"] is None else f"{h['estimate']:.2f} +- {h['sigma'] or float('nan'):.2f}"
            print(f"  heading {h['station']:<9} {h['method']:<18} {val}{rel}  {h['reason'] or ''}")
        for m, v in s["cloud_fraction"].items():
            print(f"  cloud fraction {m:<16} " + "  ".join(f"{k} {x:.3f}" for k, x in v.items()))
        for b in s["bases"]:
            if b["status"] == "ok":
                print(f"  base {b['method']:<16} {b['estimate']:.0f} +- {b['sigma']:.0f} m  [{b['ci95'][0]:.0f}, {b['ci95'][1]:.0f}]")
            else:
                print(f"  base {b['method']:<16} failed: {str(b['reason'])[:120]}")
        for b in s.get("cloud_bases", []):
            print(f"  base {b['method']:<16} {b['cloud']}: {b['estimate']:.0f} +- {b['sigma'] or float('nan'):.0f} m "
                  f"({b['integrity']}; {b['n_points']} points"
                  + ("" if b["coarse_peak_m"] is None else f", coarse peak {b['coarse_peak_m']:.0f} m") + ")")
        for t in s["tops"]:
            if t["status"] == "ok":
                print(f"  top  {t['method']:<16} {t['cloud']}: {t['estimate']:.0f} +- {t['sigma'] or float('nan'):.0f} m"
                      + ("" if t.get("base_m") is None else f" (base {t['base_m']:.0f} m)")
                      + ("" if t.get("integrity") is None else f" {t['integrity']}"))
            else:
                print(f"  top  {t['method']:<16} failed: {str(t['reason'])[:120]}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(results, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
