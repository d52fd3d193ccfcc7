"""Speed of the cloudiness estimators on drawn skies (prints figures; not a test).

    .venv/bin/python bench/bench_cloudiness.py [--sizes 256,512,1024] [--repeat 3]
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests" / "cloudiness"))

from cloudiness_synthetic import PARTLY, draw_sky, make_camera  # noqa: E402

from allsky_core.cloudiness import (  # noqa: E402
    cloud_fraction,
    pixel_footprint_areas,
    pixel_solid_angles,
    segment,
    sky_masks,
)


def _best(fn, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="256,512,1024")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    print(f"{'size':>6} {'step':<28} {'time_ms':>9}")
    for n in (int(x) for x in args.sizes.split(",")):
        cam = make_camera("equidistant", n)
        img, truth, _ = draw_sky(cam, PARTLY, sun=(40.0, 150.0))
        clear, _, _ = draw_sky(cam, (), sun=(40.0, 150.0), seed=1)
        masks = sky_masks(cam, image_uint8=img, sun_zenith_deg=40.0, sun_azimuth_deg=150.0)
        rows = [
            ("sky_masks (horizon+sun)", lambda: sky_masks(cam, image_uint8=img, sun_zenith_deg=40.0, sun_azimuth_deg=150.0)),
            ("segment hsv_thesis", lambda: segment(img, "hsv_thesis", masks.valid)),
            ("segment rbr", lambda: segment(img, "rbr", masks.valid)),
            ("segment hyta", lambda: segment(img, "hyta", masks.valid)),
            ("segment csl", lambda: segment(img, "csl", masks.valid, clear_reference=clear)),
            ("segment clear_sky_fit", lambda: segment(img, "clear_sky_fit", masks.valid, camera=cam,
                                                      sun_zenith_deg=40.0, sun_azimuth_deg=150.0)),
            ("segment clear_sky_colour", lambda: segment(img, "clear_sky_colour", masks.valid, camera=cam,
                                                         sun_zenith_deg=40.0, sun_azimuth_deg=150.0)),
            ("pixel_solid_angles", lambda: pixel_solid_angles(cam)),
            ("pixel_footprint_areas", lambda: pixel_footprint_areas(cam, 1500.0)),
            ("cloud_fraction pixel_count", lambda: cloud_fraction(truth, masks.valid)),
            ("cloud_fraction solid_angle", lambda: cloud_fraction(truth, masks.valid, definition="solid_angle", camera=cam)),
        ]
        for name, fn in rows:
            print(f"{n:6d} {name:<28} {1e3 * _best(fn, args.repeat):9.1f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
