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
METHODS = ("hsv_thesis", "rbr", "hyta", "csl", "clear_sky_fit")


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
    args = ap.parse_args(argv)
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


if __name__ == "__main__":
    raise SystemExit(main())
