"""Where two segmentations err on the reference renders, against the renders' per-pixel cloud truth.

    .venv/bin/python bench/bench_render_segmentation.py [--methods clear_sky_fit,clear_sky_colour]

For every frame of ``renders/reference/*/`` (the regression pairs) each method segments the frame
with the true camera and sun (as the pipeline does with its calibration: zenith angle < 85 deg),
and its false cloud (clear sky taken for cloud) and missed cloud are counted by region: within
20 deg of the sun, beyond 70 deg zenith angle, within 2 px of a true cloud outline, and the rest.
Truth is ``truth/frame_NNN.npz`` ``cloud_id`` > 0 (docs/formats.md); this is harness-side code.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

import numpy as np
from PIL import Image
from scipy import ndimage

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from allsky_core.camera import enu_from_zenith_azimuth  # noqa: E402
from allsky_core.cloudiness import CAMERA_METHODS, segment  # noqa: E402
from synth.harness.truth import load_truth  # noqa: E402
from synth.paths import REFERENCE_DIR  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--methods", default="clear_sky_fit,clear_sky_colour")
    args = ap.parse_args(argv)
    methods = args.methods.split(",")
    tot = {m: {} for m in methods}
    for case in sorted(p for p in pathlib.Path(REFERENCE_DIR).iterdir() if p.is_dir()):
        for stn, t in load_truth(case).items():
            cam = t.camera
            zen, _ = cam.zenith_azimuth_maps()
            d, _ = cam.unproject(cam.lens.pixel_grid())
            for fi in range(len(t.doc["frames"])):
                sun = t.frame(fi)["sun"]
                s = enu_from_zenith_azimuth(math.radians(sun["zenith_deg"]), math.radians(sun["azimuth_deg"]))
                cid = t.arrays(fi)["cloud_id"]
                with np.errstate(invalid="ignore"):
                    gam = np.degrees(np.arccos(np.clip(d @ s, -1, 1)))
                    valid = np.isfinite(zen) & (np.degrees(zen) < 85) & (cid >= 0)
                img = np.asarray(Image.open(case / stn / f"frame_{fi:03d}.png").convert("RGB"))
                tc = cid > 0
                edge = ndimage.binary_dilation(tc, iterations=2) & ~ndimage.binary_erosion(tc, iterations=2)
                zd = np.degrees(zen)
                regions = {"sun<20deg": gam < 20, "zenith>70deg": zd > 70, "edge<=2px": edge,
                           "rest": ~edge & (gam >= 20) & (zd <= 70), "all": valid}
                for m in methods:
                    par = ({"camera": cam, "sun_zenith_deg": sun["zenith_deg"], "sun_azimuth_deg": sun["azimuth_deg"]}
                           if m in CAMERA_METHODS else {})
                    pc = np.asarray(segment(img, method=m, valid_mask=valid, **par), bool)
                    fp, fn = pc & ~tc & valid, ~pc & tc & valid
                    for rn, r in regions.items():
                        rr = r & valid
                        a = tot[m].setdefault(rn, np.zeros(4))
                        a += [rr.sum(), (fp & rr).sum(), (fn & rr).sum(), (tc & rr).sum()]
    print(f"{'method':<17} {'region':<13} {'pixels':>8} {'cloud':>7} {'false':>6} {'%clear':>7} {'missed':>6} {'%cloud':>7}")
    for m, t in tot.items():
        for rn, (n, fp, fn, nc) in t.items():
            print(f"{m:<17} {rn:<13} {int(n):8d} {int(nc):7d} {int(fp):6d} {100 * fp / max(n - nc, 1):7.2f} "
                  f"{int(fn):6d} {100 * fn / max(nc, 1):7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
