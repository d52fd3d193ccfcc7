"""Pixel accuracy of every segmentation method on the hand-labelled real pair (WAHRSIS 3/4, Singapore).

    .venv/bin/python bench/bench_real_segmentation.py [--out DIR] [--no-obstacles]

Prints, per station and method, with and without the station's obstacle mask, the share of each
labelled class predicted right (clear sky away from the sun, circumsolar clear sky, cloud,
obstacle), the overall and balanced accuracy and the cloud fractions (pixel count over the whole
sky; solid angle within 70 deg). ``clear_sky_colour``'s thresholds were chosen on wahrsis3 only;
wahrsis4 is the held-out check. ``--out DIR`` writes one overlay PNG per station and method (and
the obstacle masks), atomically. Labels and images: ``tests/data/wahrsis/labels/README.md``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests" / "cloudiness"))

import real_labels as R  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None, help="directory for overlay PNGs")
    ap.add_argument("--methods", default=",".join(R.REAL_METHODS))
    args = ap.parse_args(argv)
    methods = args.methods.split(",")
    hdr = (f"{'station':<9} {'method':<17} {'obst':>4} {'sky':>6} {'circ':>6} {'cloud':>6} {'obst':>6} "
           f"{'overall':>7} {'balanc':>6} {'sky+cl':>6} {'cf_px':>6} {'cf_sa70':>7}")
    print(hdr)
    for st in R.STATIONS:
        for m in methods:
            for use in (False, True):
                r = R.score(st, m, use_obstacles=use)
                print(f"{st:<9} {m:<17} {'yes' if use else 'no':>4} {100 * r['sky']:6.1f} {100 * r['circumsolar']:6.1f} "
                      f"{100 * r['cloud']:6.1f} {100 * r['obstacle']:6.1f} {100 * r['overall']:7.1f} "
                      f"{100 * r['balanced']:6.1f} {100 * r['sky_cloud']:6.1f} {r['cf_pixel_90']:6.3f} "
                      f"{r['cf_solid_angle_70']:7.3f}", flush=True)
    if args.out:
        out = pathlib.Path(args.out)
        for st in R.STATIONS:
            R.obstacles(st).save(out / f"{st}-obstacles.png")
            for m in methods:
                _, res = R.classify(st, m)
                res.write_overlay(out / f"{st}-{m}.png", R.load_image(st))
        print(f"overlays in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
