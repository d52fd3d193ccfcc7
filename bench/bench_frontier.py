"""The geometric floor of silhouette stereo on the generator's cumulus: ideal frontier heights.

Two cameras see the same point of a cloud's outline only at its frontier
points, where the surface normal is perpendicular to both viewing rays
(Cipolla and Giblin 2000, "Visual motion of curves and surfaces"). An
outline-based cloud base (``planesweep`` ``target="edge"``, ``stereo_sparse``,
``one_camera_edge``) that triangulates the same outline point in both views
finds those points; on a cumulus with rounded sides above a flat base the
lowest lower-side frontier point lies above the base, by a number of the
cloud's shape and the viewing geometry, not of an estimator. (Outline pixels
off the frontier triangulate to points of the visual hull below the surface,
so an estimator that takes a low quantile of along-baseline heights can read
lower than this, for the wrong reason.)

This script needs no rendering. It builds the benchmark's clouds
(``bench/bench_geometry.py``: ``CLOUDS`` and ``CLOUDS_VALIDATION``) with
:func:`synth.clouds.cumulus_mesh`, takes the stations of its scene (A and B
500 m apart east-west) and, with the scene's wind, the virtual stations of the
second frame (60 s later the cloud has moved by the wind: equivalent to the
station moved the other way). For each pair of views it prints the height of
the lowest mesh vertex whose normal faces down and lies within
``asin(EPS)`` of both rays' normal planes, relative to the true base height
above station A.

Run ``.venv/bin/python bench/bench_frontier.py [--base-rounding R ...] [--random N] [--sphere]`` (about 1 s
per rounding and cloud set).

``--sphere`` shows where on the sweep's plane map the frontier points are, on an analytic
sphere (:func:`sphere_outline_heights`; 300 m radius, centre 1500 m up and 1500 m north,
stations 500 m apart east-west). A change of height moves the second view's outline along the
baseline, so the epipolar lines of the map run along it: the matched outline height equals the
tangent point's height where the outline normal is perpendicular to the baseline (the frontier
points: far side -1.2 m, near side +0.7 m), and errs most where the normal is along it, with
opposite signs on the two sides (+24 m east, -25 m west of the cloud). The sweep's
``frontier_cos`` pixels are those along-baseline ones: a low quantile of them takes the side
that errs low.

Last measured (base_rounding 1 unless named, the default then; EPS = 0.06; relative to the base height above A; pair A0B0 is
the two-camera estimators' pair at one time, the minimum is over the six pairs
of A0, B0, A1, B1):

===========  ======  ======  ============
cloud set    base    A0B0    min of six
===========  ======  ======  ============
bench         500 m  +0.045  +0.037
bench        1500 m  +0.036  +0.035
bench        3000 m  +0.005  +0.005
validation    500 m  +0.026  +0.007
validation   1500 m  +0.042  +0.006
validation   3000 m  +0.004  +0.004
===========  ======  ======  ============

With ``--random 8`` (``bench_geometry``'s random cloud sets: 30 clouds with the two above) the
A0B0 heights are +0.000 to +0.106, median +0.032, above +0.02 on 20 of 30 clouds: a two-camera
silhouette method at one time that found every frontier point exactly would still read 3 % high on
the median cloud of the default shape. The lowest of the six pairs of A0, B0, A1, B1 (both frames,
with the wind) has a median of +0.0065: more baselines reach lower on the rounded edge. (Triangulating
the frontier points themselves, the lowest epipolar plane tangent to a cloud in both views of a pair,
on the exact cloud masks of the 256 px renders scattered by -10 to +118 % per pair: there the outline
runs along the epipolar line, so the tangent pixel is uncertain by several pixels along it.)

With ``--base-rounding`` (``synth.clouds.cloud_shape``: 1 (the default then) cuts the body spheres
below their equators; 0 at them), A0B0 / min of six, both sets: 1.0: +0.004 to +0.045 /
+0.004 to +0.037; 0.5: 0 to +0.009 / 0 to +0.007; 0: 0 to +0.018 / 0 to +0.004 (two pairs
have no frontier vertex within EPS). The columns ``flat/w`` and ``widest`` give the flat
base's rms diameter over the width (0.39-0.76 at 1, 0.86-0.92 at 0.5, 0.94-1.00 at 0) and the
height of the widest extent over the thickness (0.24-0.31, 0.14-0.29, 0.01-0.11).

Against these, the plane sweep (``bench_geometry.py``, true cameras, signed
error of the altitude; surface clouds, four projections): at 256 px +0.9 to
+5.9 % (bench) and -3.0 to +3.2 % (validation); at 512 px +2.0 to +5.3 % (bench,
every cloud high, close to the frontier heights) and -0.6 to +2.9 %
(validation). At 256 px pixel-scale errors of the outlines (pixels that
straddle cloud and sky) offset part of the rise; at 512 px the sweep follows
the frontier.
"""

from __future__ import annotations

import itertools
import math
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import bench_geometry as bg  # noqa: E402
from synth.clouds import DEFAULT_BASE_ROUNDING, cumulus_mesh  # noqa: E402

#: Frontier tolerance: |n . ray| below this for both rays [-].
EPS = 0.06
#: Time between the benchmark's two frames [s].
DT_S = 60.0


def views(scene):
    """Station positions (ENU above the site) of frame 0 and the wind-equivalent ones of frame 1 [m]."""
    wind = scene["wind"]
    to = math.radians(wind["direction_deg"] + 180.0)  # the wind blows from direction_deg
    d = wind["speed_mps"] * DT_S * np.array([math.sin(to), math.cos(to), 0.0])
    out = {}
    for st in scene["stations"]:
        p = np.asarray(st["enu_m"], float)
        out[f"{st['name']}0"] = p
        out[f"{st['name']}1"] = p - d
    return out


def shape_figures(g):
    """Flat-base diameter / width and height of the widest extent / thickness of a cloud mesh [-]."""
    p = g.mesh.vertices
    flat = p[np.abs(p[:, 2] - g.base_z_m) < 1e-6]
    c = flat[:, :2].mean(axis=0)
    base_d = 2.0 * np.sqrt(np.mean(np.sum((flat[:, :2] - c) ** 2, axis=1)) * 2.0)  # rms radius of a disc x sqrt 2
    z = p[:, 2]
    edges = np.linspace(g.base_z_m, g.top_z_m, 41)
    i = np.clip(np.digitize(z, edges) - 1, 0, 39)
    span = [np.ptp(p[i == k, 0]) + np.ptp(p[i == k, 1]) if np.any(i == k) else 0.0 for k in range(40)]
    k = int(np.argmax(span))
    return base_d / g.width_m, (0.5 * (edges[k] + edges[k + 1]) - g.base_z_m) / (g.top_z_m - g.base_z_m)


def frontier_heights(cloud, v, eps=EPS, base_rounding=DEFAULT_BASE_ROUNDING):
    """Lowest frontier height of every pair of views, relative to the base height above the first view.

    Returns a dict ``"<view><view>" -> relative height`` (NaN where a pair has no frontier vertex) [-].
    """
    g = cumulus_mesh(cloud["centre_enu_m"], cloud["base_altitude_m"], cloud["top_altitude_m"], cloud["width_m"],
                     seed=cloud["seed"], base_rounding=base_rounding)
    p, n = g.mesh.vertices, g.mesh.vertex_normals
    ref = next(iter(v.values()))
    h = g.base_z_m - ref[2]
    out = {}
    for (ka, pa), (kb, pb) in itertools.combinations(v.items(), 2):
        ra = (p - pa) / np.linalg.norm(p - pa, axis=1)[:, None]
        rb = (p - pb) / np.linalg.norm(p - pb, axis=1)[:, None]
        sel = (np.abs((n * ra).sum(1)) < eps) & (np.abs((n * rb).sum(1)) < eps) & (n[:, 2] < 0)
        out[ka + kb] = float((p[sel, 2].min() - ref[2] - h) / h) if sel.any() else math.nan
    return out, shape_figures(g)


def sphere_outline_heights(centre=(250.0, 1500.0, 1500.0), radius=300.0, baseline=(500.0, 0.0), n=20000, step=500):
    """Outline heights of a sphere matched between two views on the plane map, against the true heights.

    Station A at the origin, B at ``baseline`` (east, north; same altitude). The map is the
    sweep's: ground slope ``q = (east, north) / up`` of A's rays, on which B's outline at a plane
    height ``h`` is its own slope outline shifted by ``baseline / h`` (along the baseline). For
    every ``step``-th point of A's outline, the height ``h`` at which B's outline passes through
    it (moving along the baseline) is compared with the height of A's contour-generator point
    there (the sphere's tangent point). Returns rows of (outline normal azimuth on the map [deg,
    from east, counter-clockwise], |cos| of the normal to the baseline [-], matched height [m],
    tangent-point height [m]).
    """
    c = np.asarray(centre, float)
    b = np.array([baseline[0], baseline[1], 0.0])

    def outline(station):
        v = c - station
        d = np.linalg.norm(v)
        v = v / d
        half = math.asin(radius / d)
        u1 = np.cross(v, [0.0, 0.0, 1.0])
        u1 /= np.linalg.norm(u1)
        u2 = np.cross(v, u1)
        t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
        ray = math.cos(half) * v + math.sin(half) * (np.cos(t)[:, None] * u1 + np.sin(t)[:, None] * u2)
        return ray[:, :2] / ray[:, 2:3], station + ray * d * math.cos(half)

    qa, ta = outline(np.zeros(3))
    qb, _ = outline(b)
    tang = np.roll(qa, -1, 0) - np.roll(qa, 1, 0)
    nrm = np.stack([tang[:, 1], -tang[:, 0]], 1)
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    nrm *= np.sign(np.sum((qa - qa.mean(0)) * nrm, 1))[:, None]
    bh = b[:2] / np.linalg.norm(b[:2])
    rows = []
    # B's outline as segments, in the frame (along the baseline, across it)
    rot = np.array([bh, [-bh[1], bh[0]]])
    qa_r, qb_r, n_r = qa @ rot.T, qb @ rot.T, nrm @ rot.T
    y0, y1 = qb_r[:, 1], np.roll(qb_r[:, 1], -1)
    x0, x1 = qb_r[:, 0], np.roll(qb_r[:, 0], -1)
    for i in range(0, n, step):
        y = qa_r[i, 1]
        hit = (y0 - y) * (y1 - y) <= 0
        if not hit.any():
            continue
        xs = x0[hit] + (y - y0[hit]) / (y1[hit] - y0[hit] + 1e-15) * (x1[hit] - x0[hit])
        xb = xs.max() if n_r[i, 0] > 0 else xs.min()  # the same side of B's outline
        shift = qa_r[i, 0] - xb  # = |baseline| / h
        h = float(np.linalg.norm(b[:2]) / shift) if shift > 0 else math.nan
        rows.append((math.degrees(math.atan2(nrm[i, 1], nrm[i, 0])), float(abs(nrm[i] @ bh)), h, float(ta[i, 2])))
    return rows


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("--base-rounding", type=float, nargs="*", default=[DEFAULT_BASE_ROUNDING],
                    help="the clouds' base_rounding (synth.clouds.cloud_shape), one run per value")
    ap.add_argument("--random", type=int, default=0, metavar="N",
                    help="add bench_geometry's random cloud sets random1 ... randomN")
    ap.add_argument("--sphere", action="store_true",
                    help="instead: a sphere's outline heights matched on the plane map against its tangent points")
    a = ap.parse_args(argv)
    if a.sphere:
        print("sphere of 300 m centred (250, 1500) m at 1500 m; A (0, 0), B (500, 0); normal azimuth from east")
        print(f"{'normal':>7s}  {'|cos n.b|':>9s}  {'matched h':>9s}  {'tangent h':>9s}  {'error':>7s}")
        for az, cb, h, zt in sphere_outline_heights():
            print(f"{az:7.1f}  {cb:9.2f}  {h:9.1f}  {zt:9.1f}  {h - zt:+7.1f}")
        return
    scene = bg.scene_dict("equidistant", "surface", 256, 16)
    v = views(scene)
    print(f"views (ENU, m): " + ", ".join(f"{k} ({p[0]:.0f}, {p[1]:.0f})" for k, p in v.items()))
    print(f"{'rounding':8s} {'set':10s} {'base':>6s}  {'flat/w':>6s}  {'widest':>6s}  {'A0B0':>7s}  {'min of pairs':>12s}  "
          "all pairs")
    sets = ["bench", "validation"] + [f"random{i}" for i in range(1, a.random + 1)]
    for br in a.base_rounding:
        a0b0 = []
        for name in sets:
            for c in bg.cloud_set(name):
                f, (flat, widest) = frontier_heights(c, v, base_rounding=br)
                a0b0.append(f["A0B0"])
                rest = "  ".join(f"{k} {x:+.3f}" for k, x in f.items())
                print(f"{br:8.2f} {name:10s} {c['base_altitude_m']:6.0f}  {flat:6.2f}  {widest:6.2f}  {f['A0B0']:+7.3f}  "
                      f"{np.nanmin(list(f.values())):+12.3f}  {rest}")
        x = np.asarray(a0b0, float)
        print(f"{br:8.2f} A0B0 over {np.isfinite(x).sum()} clouds: median {np.nanmedian(x):+.3f}, "
              f"{np.nanmin(x):+.3f} to {np.nanmax(x):+.3f}, above +0.02 on {int(np.sum(x > 0.02))}")


if __name__ == "__main__":
    main()
