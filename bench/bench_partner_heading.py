"""A station's heading from its partner's view: error and interval coverage on rendered pairs.

On the render directories of ``bench/bench_geometry.py`` (stations A and B 500 m apart
east-west, three cumulus, four projections, surface and volume clouds, several cloud sets) it
gives station B a wrong starting heading (the compass reading of a mount turned by
``--offsets`` degrees), calls :func:`allsky_core.calibration.relative.heading_from_partner` with
A's true camera as the partner, and prints per case the heading error and its 1-sigma (the turn's
sigma; A's heading is exact here), then per representation the median |error|, the largest, and
how often the truth lies within 1.96 sigma. B's lens and tilt are the truth's: this measures the
heading step alone.

Run ``.venv/bin/python bench/bench_partner_heading.py --out DIR [--clouds bench validation]
[--random N] [--offsets 3 -2] [--segmentation clear_sky_fit]`` (DIR as for ``bench_geometry.py``;
missing renders are made; about 3 s per heading).

Last measured (256 px, 16 spp, noise; bench, validation and random1-8 sets of the default
cumulus; offsets +3 and -2 deg; ``clear_sky_fit``; 80 cases per representation)::

    surface  median 0.097 [0.073, 0.122] deg, max 0.492, signed median -0.063; within 1.96 sigma 78/80; failed 0/80; median sigma 0.199
    volume   median 0.129 [0.112, 0.150] deg, max 0.478, signed median -0.005; within 1.96 sigma 80/80; failed 0/80; median sigma 0.249

On the undercut clouds (renders at ``base_rounding`` 1)::

    surface  median 0.089 [0.073, 0.118] deg, max 0.364, signed median -0.058; within 1.96 sigma 80/80; failed 0/80; median sigma 0.220
    volume   median 0.094 [0.065, 0.126] deg, max 0.474, signed median -0.014; within 1.96 sigma 80/80; failed 0/80; median sigma 0.249

A pixel of these images spans about 0.74 deg: the heading is found to an eighth of a pixel.
(Those are the outline fit's, ``--fit outlines``; on these isolated clouds the keypoint fit,
``--fit keypoints``, finds 6-13 SIFT matches and refuses, 16 of 16 at ``--texture 0.3``.)

Textured cumulus fields over the WAHRSIS baseline (``--field 6 --texture 0.3 --proj equisolid
equidistant --rep surface``, 24 cases; ``--field 3 --proj equisolid --rep volume``, 6 cases)::

    keypoints 3 DOF  surface median 0.063 [0.038, 0.116] deg, max 0.260; within 1.96 sigma 22/24; median sigma 0.115
                     volume  median 0.077 [0.059, 0.139] deg, max 0.186; within 1.96 sigma 6/6;   median sigma 0.196
    keypoints 1 DOF  surface median 0.067 [0.051, 0.099] deg, max 0.153; within 1.96 sigma 24/24; median sigma 0.115
                     volume  median 0.087 [0.036, 0.135] deg, max 0.141; within 1.96 sigma 6/6;   median sigma 0.196
    outlines         surface median 0.042 [0.028, 0.055] deg, max 0.118; within 1.96 sigma 24/24; median sigma 0.083
                     volume  median 0.054 [0.038, 0.080] deg, max 0.095; within 1.96 sigma 6/6;   median sigma 0.093

No failure in any of them. Where the tilts are exact, as here, the outline fit is as good; the
keypoint fit is for real skies (``bench/bench_real_pair.py --partner``), where the outline fit's
matching has several turns and the mounts a relative tilt.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import bench_geometry as bg  # noqa: E402
from allsky_core import Camera  # noqa: E402
from allsky_core.calibration.relative import _turned_camera, heading_from_partner  # noqa: E402
from allsky_core.calibration.relative_keypoints import heading_from_keypoints  # noqa: E402
from synth.harness.report import median_interval  # noqa: E402


#: The textured-field cases (``--field N``): a cumulus field like ``scenes/wahrsis_like.toml`` (cloud
#: fraction 0.35, bases 700-2000 m) over two stations 101 m apart north-south, as the WAHRSIS pair.
FIELD_BASELINE_ENU_M = (-2.3, 101.4, 0.0)


def field_case_dir(out, projection, representation, seed, texture, size=256, spp=16):
    """Render folder of one textured-field case (rendered when missing)."""
    out = pathlib.Path(out)
    rd = out / f"field{seed}_{projection}_{representation}_{size}_{spp}_tex{texture:g}"
    if not (rd / "B" / "observation.json").exists():
        from synth.render import render_scene
        from synth.scene import load_scene

        d = bg.scene_dict(projection, representation, size, spp, texture=texture)
        d["name"] = f"partner_field_{projection}_{representation}"
        d["clouds"] = [{"type": "field", "cloud_fraction": 0.35, "base_altitude_m": [700.0, 2000.0],
                        "thickness_m": [400.0, 1400.0], "width_m": [300.0, 1500.0], "extent_m": 6000.0,
                        "centre_enu_m": [0.0, 50.0], "seed": int(seed)}]
        a = d["stations"][0]["enu_m"]
        d["stations"][1]["enu_m"] = [a[0] + FIELD_BASELINE_ENU_M[0], a[1] + FIELD_BASELINE_ENU_M[1],
                                     a[2] + FIELD_BASELINE_ENU_M[2]]
        t = time.perf_counter()
        render_scene(load_scene(d), rd, progress=False)
        print(f"rendered {rd.name} in {time.perf_counter() - t:.0f} s", flush=True)
    return rd


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--clouds", nargs="*", default=["bench", "validation"])
    ap.add_argument("--random", type=int, default=0)
    ap.add_argument("--proj", nargs="*", default=["equidistant", "equisolid", "orthographic", "stereographic"])
    ap.add_argument("--rep", nargs="*", default=["surface", "volume"])
    ap.add_argument("--offsets", nargs="*", type=float, default=[3.0, -2.0])
    ap.add_argument("--segmentation", default="clear_sky_fit")
    ap.add_argument("--fit", choices=("outlines", "keypoints"), default="outlines",
                    help="outlines: heading_from_partner; keypoints: heading_from_keypoints")
    ap.add_argument("--dof", type=int, default=3, help="--fit keypoints: 3 (turn and tilt, default) or 1 (turn)")
    ap.add_argument("--texture", type=float, default=0.0, help="render.cloud_texture of the surface clouds")
    ap.add_argument("--field", type=int, default=0,
                    help="instead of the geometry benchmark's clouds, N textured cumulus fields (seeds 1..N) over "
                         "a 101 m baseline (FIELD_BASELINE_ENU_M)")
    a = ap.parse_args(argv)
    sets = list(a.clouds) + [f"random{i}" for i in range(1, a.random + 1)]
    if a.field:
        sets = [f"field{i}" for i in range(1, a.field + 1)]
    rows = []
    for name in sets:
        for rep in a.rep:
            for proj in a.proj:
                tex = a.texture if rep == "surface" else 0.0
                rd = (field_case_dir(a.out, proj, rep, int(name[5:]), tex) if name.startswith("field")
                      else bg.case_dir(a.out, proj, rep, 256, 16, clouds=name, texture=tex))
                oa, ta, ia, _ = bg.load_station(rd, "A")
                ob, tb, ib, _ = bg.load_station(rd, "B")
                ca, cb = Camera.from_dict(ta["camera"]), Camera.from_dict(tb["camera"])
                for off in a.offsets:
                    start = _turned_camera(cb, -off)
                    t = time.process_time()
                    try:
                        if a.fit == "keypoints":
                            r = heading_from_keypoints(ib, start, ia, ca, ob["position"], oa["position"],
                                                       segmentation=a.segmentation, utc=oa["frames"][0]["utc"],
                                                       dof=a.dof)
                        else:
                            r = heading_from_partner(ib, start, ia, ca, ob["position"], oa["position"],
                                                     segmentation=a.segmentation, utc=oa["frames"][0]["utc"])
                    except Exception as e:  # report, do not hide
                        print(f"{name}:{proj}/{rep} offset {off:+g}: FAILED {type(e).__name__}: {e}", flush=True)
                        rows.append((rep, off, math.nan, math.nan))
                        continue
                    err = (r.heading_deg - cb.mount.heading_deg + 180.0) % 360.0 - 180.0
                    rows.append((rep, off, err, r.sigma_turn_deg))
                    tilt = r.diagnostics.get("relative_tilt_deg")
                    if tilt is not None:
                        print(f"    relative tilt (rotation about east, north) {tilt[0]:+.3f} {tilt[1]:+.3f} deg",
                              flush=True)
                    print(f"{name}:{proj}/{rep} offset {off:+g}: error {err:+.3f} deg, sigma {r.sigma_turn_deg:.3f}, "
                          f"{r.diagnostics['n_inliers']} inliers, {len(r.diagnostics['rounds'])} rounds, "
                          f"{time.process_time() - t:.1f} s CPU", flush=True)
    print("\nsummary: |heading error| median [95 % bootstrap], max; truth within 1.96 sigma; failures")
    for rep in a.rep:
        e = np.array([x[2] for x in rows if x[0] == rep], float)
        s = np.array([x[3] for x in rows if x[0] == rep], float)
        ok = np.isfinite(e)
        if not ok.any():
            print(f"{rep:8s} no heading")
            continue
        med, lo, hi = median_interval(np.abs(e[ok]))
        cover = int(np.sum(np.abs(e[ok]) <= 1.96 * s[ok]))
        print(f"{rep:8s} median {med:.3f} [{lo:.3f}, {hi:.3f}] deg, max {np.max(np.abs(e[ok])):.3f}, "
              f"signed median {np.median(e[ok]):+.3f}; within 1.96 sigma {cover}/{ok.sum()}; "
              f"failed {int((~ok).sum())}/{e.size}; median sigma {np.median(s[ok]):.3f}")


if __name__ == "__main__":
    main()
