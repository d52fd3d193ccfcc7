"""The field pipeline on the real WAHRSIS pair, per exposure choice: what a field team would read.

For each choice of frame image (the low, med or high member of each bracket, or the Mertens
fusion) the pair is ingested, estimated and summarised: each station's heading (sun, and joined
with the partner fit where used) with sigma, the relative heading, the cloud fraction of every
segmentation, the scene cloud base of every two-camera method and the cloud tops, each with
its sigma and 95 % interval. There is no truth for this moment; the figures show whether the
methods agree with one another and across exposures.

    python bench/bench_real_pair.py [--images DIR] [--out DIR] [--json OUT]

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
    out = {"headings": [], "cloud_fraction": {}, "bases": [], "tops": []}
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
        elif r["estimator"] == "cloud_top":
            out["tops"].append({"method": r["method"], "cloud": r.get("cloud"), "status": r["status"],
                                "estimate": r.get("estimate"), "sigma": r.get("sigma"), "reason": r.get("reason")})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    full = REPO / ".." / "shared" / "real" / "wahrsis"
    p.add_argument("--images", default=str(full if (full / "wahrsis3").is_dir() else REPO / "tests" / "data" / "wahrsis"))
    p.add_argument("--choices", default=",".join(CHOICES))
    p.add_argument("--json", help="write the summaries as JSON")
    args = p.parse_args(argv)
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
            rc = cli(["estimate", str(out), "--no-progress"])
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
        for t in s["tops"]:
            if t["status"] == "ok":
                print(f"  top  {t['method']:<16} {t['cloud']}: {t['estimate']:.0f} +- {t['sigma'] or float('nan'):.0f} m")
            else:
                print(f"  top  {t['method']:<16} failed: {str(t['reason'])[:120]}")
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(results, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
