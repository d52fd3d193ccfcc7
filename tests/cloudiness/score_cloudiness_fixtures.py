"""Print accuracy and cloud-fraction errors of every method on the rendered fixtures.

    .venv/bin/python tests/cloudiness/score_cloudiness_fixtures.py [--methods hyta,csl] [--rep volume]
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).parent))

from cloudiness_rendered import load_cases, score_case  # noqa: E402

DATA = pathlib.Path(__file__).parent / "data" / "rendered"
METHODS = ("hsv_thesis", "rbr", "hyta", "csl", "clear_sky_fit", "clear_sky_colour")


def fixture_cases(rep):
    out = []
    for d in sorted((DATA / rep).iterdir()):
        sky, proj = d.name.split("_", 1)
        if sky == "clearlib":
            continue
        # The csl reference is the library render (other time, other seeds), never the case itself.
        clear = DATA / rep / f"clearlib_{proj}"
        for c in load_cases(d, name=f"{rep}/{d.name}", clear_dir=clear if clear.exists() else None):
            out.append((sky, proj, c))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--rep", default="volume,surface")
    ap.add_argument("--summary", action="store_true", help="per method and projection: mean/min accuracy, max |error|")
    ap.add_argument("--overlays", default=None, help="directory to write one overlay PNG per case and method")
    args = ap.parse_args(argv)
    if args.overlays:
        return overlays(args.methods.split(","), args.rep.split(","), pathlib.Path(args.overlays))
    if args.summary:
        return summary(args.methods.split(","), args.rep.split(","))
    hdr = f"{'case':<34} {'method':<11} {'acc':>6} {'d_pix':>6} {'d_area':>6} {'d_sa':>6} {'truth_sa':>8} {'okta':>4} {'thr':>7}"
    for rep in args.rep.split(","):
        print(hdr)
        for sky, proj, c in fixture_cases(rep):
            for m in args.methods.split(","):
                r = score_case(c, m)
                print(f"{c.name:<34} {m:<11} {100 * r['accuracy']:6.1f} {100 * r['err_pixel_count']:6.1f} "
                      f"{100 * r['err_area']:6.1f} {100 * r['err_solid_angle']:6.1f} {r['truth_solid_angle']:8.3f} "
                      f"{r['okta']:4d} {r['threshold']:7.3f}")
    return 0


def overlays(methods, reps, out: pathlib.Path) -> int:
    from allsky_core.cloudiness import analyse_cloudiness

    for rep in reps:
        for sky, proj, c in fixture_cases(rep):
            for m in methods:
                extra = {"clear_reference": c.clear_image} if m == "csl" else {}
                res = analyse_cloudiness(c.image, c.camera, method=m, utc=c.utc, latitude_deg=c.latitude_deg,
                                         longitude_deg=c.longitude_deg, station_altitude_m=c.altitude_m, **extra)
                p = res.write_overlay(out / rep / f"{sky}_{proj}_{m}.png", c.image)
                print(p)
    return 0


def summary(methods, reps) -> int:
    """Per method and projection over the cases (surface overcast apart: it renders black)."""
    import numpy as np

    rows = {}
    for rep in reps:
        for sky, proj, c in fixture_cases(rep):
            group = "surface overcast" if (rep == "surface" and sky == "overcast") else "all other"
            for m in methods:
                rows.setdefault((group, m, proj.split("_")[0]), []).append(score_case(c, m))
    print(f"{'cases':<17} {'method':<14} {'projection':<14} {'n':>3} {'acc_mean':>8} {'acc_min':>7} "
          f"{'max|d_pix|':>10} {'max|d_area|':>11} {'max|d_sa|':>9}  (accuracy %, errors in percentage points)")
    for (group, m, proj), rs in sorted(rows.items(), key=lambda kv: (kv[0][0] != "all other", kv[0][1], kv[0][2])):
        acc = np.array([r["accuracy"] for r in rs]) * 100
        e = {d: 100 * max(abs(r[f"err_{d}"]) for r in rs) for d in ("pixel_count", "area", "solid_angle")}
        print(f"{group:<17} {m:<14} {proj:<14} {len(rs):3d} {acc.mean():8.1f} {acc.min():7.1f} "
              f"{e['pixel_count']:10.1f} {e['area']:11.1f} {e['solid_angle']:9.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
