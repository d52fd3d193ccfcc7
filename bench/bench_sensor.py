"""Render time of the ``allsky_fisheye`` sensor against Mitsuba's ``perspective`` sensor.

Same scene (constant sky, a ground disc and a few diffuse balls, ``path``
integrator), same pixel count and samples per pixel, in one process. Renders
are interleaved (ours, perspective, ours, ...) so that load from other
processes hits both alike; the figure is the median of the repeats after one
warm-up render each (the warm-up includes JIT compilation and is printed
separately).

Cases:

* ``rectilinear`` — our sensor in rectilinear mode with the perspective
  sensor's fov and orientation: identical rays, so the ratio is the sensor's
  own overhead (goal <= 1.15);
* ``equidistant`` — a 190 deg fisheye of the same pixel count (different rays;
  the pixels outside the image circle cost almost nothing), for information;
* ``aov`` — the rectilinear case through the ``aov`` integrator
  (depth, position, shape index), as the ground truth is rendered;
* ``rect-nodiff`` — the rectilinear case without ray differentials
  (``"differentials": False``), to show what they cost.

Run: ``.venv/bin/python bench/bench_sensor.py [--size 256] [--spp 16] [--repeats 7]``
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np


def _scene_objects(integrator: dict) -> dict:
    objs = {
        "type": "scene",
        "integrator": integrator,
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 0.6, 0.8]}},
        "ground": {"type": "disk", "to_world": None,
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.3}}},
    }
    rng = np.random.default_rng(0)
    for i in range(12):
        az, el = rng.uniform(0, 2 * math.pi), rng.uniform(math.radians(10), math.radians(80))
        dist = rng.uniform(20, 60)
        c = dist * np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])
        objs[f"ball_{i}"] = {"type": "sphere", "center": c.tolist(), "radius": float(rng.uniform(2, 6)),
                             "bsdf": {"type": "diffuse",
                                      "reflectance": {"type": "rgb", "value": rng.uniform(0.1, 0.9, 3).tolist()}}}
    return objs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512, help="image width and height [px]")
    ap.add_argument("--spp", type=int, default=16, help="samples per pixel")
    ap.add_argument("--repeats", type=int, default=7, help="timed renders per sensor")
    args = ap.parse_args(argv)

    from synth.backend import init_mitsuba

    mi = init_mitsuba()
    import drjit as dr

    from allsky_core import Camera, Lens, Mount
    from synth.sensor import sensor_dict, to_world_matrix

    n = args.size
    fov_x = 90.0
    f = (n / 2) / math.tan(math.radians(fov_x) / 2)
    rect = Camera(Lens("rectilinear", f, (n - 1) / 2, (n - 1) / 2, n, n, 150.0),
                  Mount(heading_deg=20.0, tilt_deg=30.0, tilt_azimuth_deg=200.0))
    fish = Camera(Lens.from_fov("equidistant", 190.0, n / 2 - 2, n, n))
    pos = [0.0, 0.0, 1.5]
    m = to_world_matrix(rect, pos) @ np.diag([-1.0, -1.0, 1.0, 1.0])  # Mitsuba: +x left, +y up
    perspective = {"type": "perspective", "fov": fov_x, "fov_axis": "x",
                   "to_world": mi.ScalarTransform4f(m.tolist()),
                   "film": {"type": "hdrfilm", "width": n, "height": n, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": args.spp}}

    def load(sensor, integrator):
        objs = _scene_objects(integrator)
        objs["ground"]["to_world"] = mi.ScalarTransform4f().scale([500.0, 500.0, 1.0])
        objs["sensor"] = sensor
        return mi.load_dict(objs)

    path = {"type": "path", "max_depth": 4}
    aov = {"type": "aov", "aovs": "dd:depth,pp:position,si:shape_index"}
    cases = {
        "rectilinear": (load(sensor_dict(rect, pos, spp=args.spp), path), load(perspective, path)),
        "equidistant": (load(sensor_dict(fish, pos, spp=args.spp), path), load(perspective, path)),
        "aov": (load(sensor_dict(rect, pos, spp=args.spp), aov), load(perspective, aov)),
        "rect-nodiff": (load({**sensor_dict(rect, pos, spp=args.spp), "differentials": False}, path),
                        load(perspective, path)),
    }

    def timed(scene, seed):
        t0 = time.perf_counter()
        img = mi.render(scene, seed=seed)
        dr.eval(img)
        dr.sync_thread()
        return time.perf_counter() - t0, img

    print(f"variant {mi.variant()}, {n}x{n} px, {args.spp} spp, {args.repeats} repeats (median)")
    print(f"{'case':<12} {'ours [s]':>9} {'persp [s]':>10} {'ratio':>6}   first render ours / persp [s]"
          "   same-seed mean |ours - persp|")
    worst = 0.0
    for name, (ours, ref) in cases.items():
        (f_ours, img_ours), (f_ref, img_ref) = timed(ours, 0), timed(ref, 0)
        # Same rays give the same image for the same seed (aov: position channels only;
        # perspective's depth starts at its near clip plane, and shape_index numbering
        # changes from one scene load to the next).
        ch = slice(1, 4) if name == "aov" else slice(None)
        same = "" if name == "equidistant" else \
            f"{np.abs(np.array(img_ours)[..., ch] - np.array(img_ref)[..., ch]).mean():.2e}"
        t_ours, t_ref = [], []
        for r in range(args.repeats):
            t_ours.append(timed(ours, r + 1)[0])
            t_ref.append(timed(ref, r + 1)[0])
        mo, mr = statistics.median(t_ours), statistics.median(t_ref)
        if name != "equidistant":
            worst = max(worst, mo / mr)
        print(f"{name:<12} {mo:9.4f} {mr:10.4f} {mo / mr:6.3f}   {f_ours:.3f} / {f_ref:.3f}"
              f"{'':>19}{same}")
    print(f"worst same-ray ratio {worst:.3f} (goal <= 1.15): {'met' if worst <= 1.15 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
