"""Cloud bases against the shape of the cloud's lower edge: which part of their error is the cloud's.

Renders (or reuses) ``bench/bench_geometry.py``'s scenes (stations 500 m apart, three cumulus at
500, 1500 and 3000 m, 256 px, 16 spp, noise on, four projections, surface and volume clouds, both
cloud sets) at three ``base_rounding`` values of the cumulus generator (:func:`synth.clouds.cloud_shape`):
1 (the body spheres cut below their equators, an undercut, rounded lower edge; the default when
this was measured), 0.5 (the default now) and 0 (sides meeting the flat base at right angles).
With the true cameras it runs the two-camera plane sweep on the far outline (``target="edge"``) at
three lower quantiles of the along-baseline outline heights (``edge_quantile``: 0.05, the default,
chosen on the bench clouds at rounding 1; 0.25; 0.5), the ZNCC sweep (``target="base"``) and sparse
stereo, and prints, per rounding, representation and estimator, the median |relative error| and
the median signed error over the 24 clouds (both sets). The figures below were segmented with
``hyta``; ``bench/bench_geometry.py`` gives the default rounding's with the harness's
``clear_sky_fit``.

The ideal heights of the lower outline (``bench/bench_frontier.py --base-rounding 1 0.5 0``): +0.4 to
+4.5 % above the base at 1, 0 to +0.9 % at 0.5, 0 to +1.8 % at 0.

Last measured (median |relative error| / median signed error, 24 clouds each; 22-23 for sparse
stereo, which leaves some clouds out):

==========================  =============  =============  =============  =============  =============  =============
estimator                   volume, 1      volume, 0.5    volume, 0      surface, 1     surface, 0.5   surface, 0
==========================  =============  =============  =============  =============  =============  =============
plane sweep q = 0.05        0.022/+0.017   0.022/-0.019   0.056/-0.056   0.022/+0.021   0.006/-0.006   0.006/-0.006
plane sweep q = 0.25        0.035/+0.035   0.010/+0.002   0.027/-0.012   0.030/+0.030   0.004/+0.001   0.003/-0.001
plane sweep q = 0.5         0.063/+0.063   0.023/+0.020   0.022/+0.007   0.046/+0.046   0.007/+0.007   0.004/+0.003
ZNCC sweep (base)           0.090/+0.090   0.055/+0.035   0.022/+0.016   0.129/+0.090   0.131/+0.043   0.298/-0.033
sparse stereo               0.047/+0.034   0.019/-0.011   0.034/-0.018   0.023/+0.022   0.012/-0.012   0.015/-0.015
==========================  =============  =============  =============  =============  =============  =============

On surface clouds whose sides meet the base (0.5, 0) the far-outline sweep is within 0.3-0.7 %
at any quantile: the outline is the base's edge. On the undercut edge (1) it reads high by the
rise of the rounded edge, and the default quantile (0.05, chosen on these clouds) takes the lowest
outline heights to offset it. Volume clouds have soft sides (``synth.clouds.EDGE_SOFTNESS``): their
outline heights spread both ways, and the quantile that gives the best median moves from 0.05 (1)
to 0.25 (0.5) to 0.5 (0). No fixed quantile is within 2 % on all three shapes (the best,
0.25: 3.5 %, 1.0 %, 2.7 %), so the two-camera base error on volume clouds is 1-6 % depending on a
shape that a field campaign does not know.

With four of ``bench_geometry``'s random cloud sets added (``--random 4``: 72 volume clouds, 67 matched
to a true cloud; 59-60 for sparse stereo), median |relative error| [95 % bootstrap interval] / median
signed error, volume clouds:

==========================  ===========================  ===========================  ===========================
estimator                   rounding 1                   rounding 0.5                 rounding 0
==========================  ===========================  ===========================  ===========================
plane sweep q = 0.05        0.038 [0.028, 0.052] +0.031  0.022 [0.017, 0.033] -0.011  0.048 [0.028, 0.055] -0.034
plane sweep q = 0.25        0.044 [0.035, 0.064] +0.044  0.020 [0.013, 0.028] +0.006  0.025 [0.017, 0.044] -0.009
plane sweep q = 0.5         0.062 [0.051, 0.080] +0.062  0.028 [0.021, 0.032] +0.024  0.026 [0.017, 0.040] +0.013
ZNCC sweep (base)           0.085 [0.060, 0.099] +0.085  0.057 [0.046, 0.074] +0.053  0.033 [0.023, 0.052] +0.032
sparse stereo               0.037 [0.030, 0.049] +0.032  0.017 [0.013, 0.024] -0.002  0.032 [0.024, 0.040] -0.026
==========================  ===========================  ===========================  ===========================

The larger sample keeps the picture: on the default, undercut edge every estimator reads high by the
edge's rise, and on a square edge the low quantile reads low. At rounding 0.5 (a base that meets the
sides at a steep angle, still rounded) sparse stereo is 1.7 % and the sweep 2.0-2.2 %. The rendering
of the 48 new scenes and the estimators on all 72 cases took 21 min on two cores.

Measured again in one spell, bulk against microphysical volume clouds (``--rep volume_bulk volume``,
both sets, 24 clouds; median |relative error| / median signed error):

==========================  =============  =============  =============  =============  =============  =============
estimator                   bulk, 1        bulk, 0.5      bulk, 0        micro, 1       micro, 0.5     micro, 0
==========================  =============  =============  =============  =============  =============  =============
plane sweep q = 0.05        0.020/+0.011   0.024/-0.020   0.056/-0.056   0.030/+0.014   0.030/+0.012   0.038/-0.006
plane sweep q = 0.25        0.036/+0.036   0.010/+0.002   0.033/-0.016   0.045/+0.045   0.033/+0.027   0.031/+0.014
plane sweep q = 0.5         0.059/+0.059   0.023/+0.020   0.022/+0.003   0.059/+0.059   0.041/+0.041   0.033/+0.026
ZNCC sweep (base)           0.090/+0.090   0.055/+0.035   0.022/+0.016   0.095/+0.095   0.061/+0.060   0.070/+0.059
sparse stereo               0.051/+0.040   0.019/-0.011   0.034/-0.018   0.048/+0.034   0.035/+0.001   0.033/-0.006
==========================  =============  =============  =============  =============  =============  =============

The default sweep reads 3.0-3.8 % on the microphysical clouds whatever the edge (2.0-5.6 % on the
bulk ones): the scattered light at the visible base lifts it by about the same amount on every
shape. The default ``--rep`` stays ``surface volume_bulk`` (the figures above it); ``volume`` is the
microphysical volume.

Usage: ``python bench/bench_base_shape.py [--out DIR] [--rounding R ...] [--rep surface volume] [--random N]``
(about 1 min per rounding and representation once rendered; rendering adds 8 s per scene).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import bench_geometry as bg  # noqa: E402
from allsky_core import Camera  # noqa: E402
from allsky_core.geometry import cloud_base_plane_sweep, cloud_base_stereo_sparse  # noqa: E402
from synth.harness.report import median_interval  # noqa: E402

PROJECTIONS = ("equidistant", "equisolid", "orthographic", "stereographic")
QUANTILES = (0.05, 0.25, 0.5)


def errors(rd):
    """Signed relative errors of every estimator's per-cloud bases in one render folder."""
    oa, ta, ia, na = bg.load_station(rd, "A")
    ob, tb, ib, _ = bg.load_station(rd, "B")
    ca, cb = Camera.from_dict(ta["camera"]), Camera.from_dict(tb["camera"])
    pa, pb = oa["position"], ob["position"]
    utc = oa["frames"][0]["utc"]
    runs = {f"plane_sweep q={q:g}": (lambda q=q: cloud_base_plane_sweep([ia, ib], [ca, cb], [pa, pb], utc=utc,
                                                                          edge_quantile=q)) for q in QUANTILES}
    runs["zncc_sweep (base)"] = lambda: cloud_base_plane_sweep([ia, ib], [ca, cb], [pa, pb], utc=utc, target="base")
    runs["stereo_sparse"] = lambda: cloud_base_stereo_sparse(ia, ib, ca, cb, pa, pb, utc=utc)
    return bg.base_errors(runs, rd, na, ta)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    ap.add_argument("--rounding", type=float, nargs="*", default=[1.0, 0.5, 0.0])
    ap.add_argument("--rep", nargs="*", default=["surface", "volume_bulk"],
                    help="bench_geometry representations (default: surface and the bulk volumes its figures "
                         "were measured on; volume: microphysical)")
    ap.add_argument("--random", type=int, default=0, metavar="N",
                    help="add bench_geometry's random cloud sets random1 ... randomN to the two sets")
    a = ap.parse_args(argv)
    sets = ["bench", "validation"] + [f"random{i}" for i in range(1, a.random + 1)]
    out = pathlib.Path(a.out or tempfile.mkdtemp(prefix="bench_base_shape_"))
    print(f"{'rounding':>8s} {'clouds':8s} {'estimator':22s} {'median |rel|':>12s} {'95 % interval':>14s} "
          f"{'median rel':>10s} {'n':>3s}")
    for rep in a.rep:
        for br in a.rounding:
            pooled = {}
            for proj in PROJECTIONS:
                for clouds in sets:
                    for k, v in errors(bg.case_dir(out, proj, rep, 256, 16, clouds=clouds, base_rounding=br)).items():
                        pooled.setdefault(k, []).extend(v)
            for k, v in pooled.items():
                v = np.asarray(v, float)
                med, lo, hi = median_interval(np.abs(v))
                print(f"{br:8.2f} {rep:8s} {k:22s} {med:12.3f} [{lo:.3f}, {hi:.3f}] {np.median(v):+10.3f} {v.size:3d}",
                      flush=True)


if __name__ == "__main__":
    main()
