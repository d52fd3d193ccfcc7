"""Geometry estimators on analytic skies (no Mitsuba): figures per method, projection and base.

A textured cloud layer on a horizontal plane (``tests/geometry/geometry_skysim.py``)
is drawn through each of the four fisheye projections (256 px, 180 deg) from
stations A and B 500 m apart (and C 500 m north for the network), at bases
500-3000 m; for one camera the layer moves with a 10 m/s wind for 30 s. The
cameras are exact, so these figures measure matching and geometry only.

Usage: ``python bench/bench_geometry_analytic.py``
"""

from __future__ import annotations

import pathlib
import sys
import time

import numpy as np
import pymap3d

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "geometry"))

import geometry_skysim as sky  # noqa: E402
from allsky_core.geometry import (  # noqa: E402
    cloud_base_network,
    cloud_base_one_camera,
    cloud_base_plane_sweep,
    cloud_base_stereo_sparse,
    wind_displacement_m,
)

SITE = (53.33, -9.90, 20.0)


def main():
    pos = [pymap3d.enu2geodetic(*p, *SITE) for p in ([0, 0, 0], [500, 0, 0], [0, 500, 0])]
    field = sky.plane_field(seed=5)
    res = {}
    for proj in ("equidistant", "equisolid", "orthographic", "stereographic"):
        cam = sky.camera(proj, 256)
        for h in (500.0, 1000.0, 1500.0, 2000.0, 3000.0):
            imgs = [sky.render_plane(cam, p, h, field) for p in ([0, 0, 0], [500, 0, 0], [0, 500, 0])]
            w = wind_displacement_m(10.0, 250.0, 30.0)
            moved = sky.render_plane(cam, [0, 0, 0], h, field, shift_m=w)
            runs = {
                "one_camera_tracking": lambda: cloud_base_one_camera(imgs[0], moved, cam, 30.0, 10.0, 250.0,
                                                                     station_altitude_m=SITE[2]),
                "stereo_sparse": lambda: cloud_base_stereo_sparse(imgs[0], imgs[1], cam, cam, pos[0], pos[1]),
                "plane_sweep": lambda: cloud_base_plane_sweep(imgs[:2], [cam] * 2, pos[:2]),
                "network_sparse": lambda: cloud_base_network(imgs, [cam] * 3, pos),
            }
            for name, fn in runs.items():
                t = time.perf_counter()
                try:
                    r = fn()
                    rel = (r.altitude_m - SITE[2] - h) / h
                    print(f"{proj:14s} {h:6.0f} m {name:20s} {r.altitude_m - SITE[2]:8.1f} m  rel {rel:+.4f}  "
                          f"sigma {r.sigma_m:6.1f} m  n {r.n_inliers:5d}  {time.perf_counter() - t:.1f} s", flush=True)
                except Exception as e:
                    rel = float("nan")
                    print(f"{proj:14s} {h:6.0f} m {name:20s} FAILED {type(e).__name__}: {e}", flush=True)
                res.setdefault(name, []).append(abs(rel))
    print("\nsummary: |relative error| over 4 projections x 5 bases")
    for name, v in res.items():
        v = np.asarray(v)
        ok = v[np.isfinite(v)]
        print(f"{name:20s} median {np.median(ok):.4f}  max {np.max(ok):.4f}  failed {np.sum(~np.isfinite(v))}/{v.size}")


if __name__ == "__main__":
    main()
