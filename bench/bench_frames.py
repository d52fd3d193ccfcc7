"""Two cameras and two frames: the later frames as stations of one plane sweep.

A cloud carried by the wind looks from a station at a later frame as it looked at the first from
the station moved against the wind (:func:`allsky_core.geometry.frame_station`). Two cameras and
two frames 60 s apart therefore make four views and six baselines, whose lowest frontier points
reach further down a cloud's rounded lower edge than one pair's (``bench/bench_frontier.py``: the
lowest of the six pairs is +0.65 % above the base on the median of 30 clouds, the pair alone
+3.2 %; the sweep pairs the first view with each of the other three). This script runs the
default far-outline sweep
(:func:`~allsky_core.geometry.cloud_base_plane_sweep`) on ``bench/bench_geometry.py``'s renders
(rendered when missing) with the two stations of the first frame, and with those plus both
stations' second frames as stations at their wind-shifted positions (the observation's wind and
the frames' times), with the true cameras. It prints the median |relative error| of the height
above the station with its 95 % bootstrap interval over the clouds, and the median signed error.

Last measured (base_rounding 1, the default then; 256 px, 16 spp, noise, the bench and validation sets and 8 random sets, four lenses,
default settings; median |rel| [interval] / signed, clouds):

==========================  ==================================  ==================================
views                       surface                             volume
==========================  ==================================  ==================================
A0 B0 (one pair)            0.027 [0.022, 0.032] / +0.026, 114  0.041 [0.032, 0.047] / +0.030, 104
A0 B0 A1 B1 (two frames)    0.027 [0.023, 0.030] / +0.020, 118  0.033 [0.025, 0.038] / +0.003, 108
==========================  ==================================  ==================================

On volume clouds the second frames bring the median down by a fifth and take away most of the
bias, but not to 2 %; on surface clouds the median does not move. The sweep's quantile (0.05) was
kept (on the volume clouds 0.25 and 0.5 gave 0.047 and 0.071 with four views). The wind must be
known at cloud level, as for the one-camera base. The 160 cases took 8 min on two cores.

Measured again on the default lower edge now (base_rounding 0.5), bulk against microphysical volume
clouds in one spell (``--rep volume_bulk volume --random 8``, both rendered again; median |rel|
[interval] / signed, clouds):

==========================  ==================================  ==================================
views                       bulk volume                         microphysical volume
==========================  ==================================  ==================================
A0 B0 (one pair)            0.021 [0.016, 0.028] / -0.008, 104  0.041 [0.032, 0.052] / +0.010, 101
A0 B0 A1 B1 (two frames)    0.038 [0.030, 0.050] / -0.037, 108  0.039 [0.030, 0.051] / -0.022, 105
==========================  ==================================  ==================================

On this edge the second frames no longer help: on the bulk volumes they double the error and turn
it low (the wind-shifted views see the soft sides lower down), on the microphysical ones they trade
a high single-pair bias for a low one at the same median. The default representations are now
surface and the microphysical volume (``volume``); ``volume_bulk`` gives the old clouds.

Usage: ``python bench/bench_frames.py [--out DIR] [--rep surface volume] [--clouds SET ...] [--random N]``
(about 2 s per case once rendered).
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
from allsky_core.geometry import cloud_base_plane_sweep, frame_station  # noqa: E402
from synth.harness.report import median_interval  # noqa: E402

PROJECTIONS = ("equidistant", "equisolid", "orthographic", "stereographic")


def errors(rd):
    """Signed relative errors (height above station A) per cloud: one pair, and the pair with its later frames."""
    frames = {(st, f): bg.load_station(rd, st, f) for st in "AB" for f in (0, 1)}
    obs_a = frames[("A", 0)][0]
    wind, t0 = obs_a["wind"], obs_a["frames"][0]["utc"]
    dt = (np.datetime64(obs_a["frames"][1]["utc"].rstrip("Z")) - np.datetime64(t0.rstrip("Z"))) / np.timedelta64(1, "s")
    imgs, cams, positions = [], [], []
    for f in (0, 1):
        for st in "AB":
            obs, tr, img, _ = frames[(st, f)]
            p = obs["position"]
            imgs.append(img)
            cams.append(Camera.from_dict(tr["camera"]))
            positions.append(p if f == 0 else frame_station(p, wind["speed_mps"], wind["direction_deg"], float(dt)))
    _, ta, _, na = frames[("A", 0)]
    runs = {name: (lambda k=k: cloud_base_plane_sweep(imgs[:k], cams[:k], positions[:k], utc=t0))
            for name, k in (("A0 B0", 2), ("A0 B0 A1 B1", 4))}
    return bg.base_errors(runs, rd, na, ta, below_m=obs_a["position"]["altitude_m"])


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    ap.add_argument("--rep", nargs="*", default=["surface", "volume"],
                    help="bench_geometry representations (default: surface and the microphysical volume; "
                         "volume_bulk: the bulk volumes of the first figures)")
    ap.add_argument("--clouds", nargs="*", default=["bench", "validation"])
    ap.add_argument("--random", type=int, default=0, metavar="N")
    a = ap.parse_args(argv)
    sets = list(a.clouds) + [f"random{i}" for i in range(1, a.random + 1)]
    out = pathlib.Path(a.out or tempfile.mkdtemp(prefix="bench_frames_"))
    print(f"{'rep':8s} {'views':12s} {'median |rel|':>12s} {'95 % interval':>16s} {'median rel':>10s} {'n':>4s}")
    for rep in a.rep:
        pooled = {}
        for name in sets:
            for proj in PROJECTIONS:
                for k, v in errors(bg.case_dir(out, proj, rep, 256, 16, clouds=name)).items():
                    pooled.setdefault(k, []).extend(v)
        for k, v in pooled.items():
            v = np.asarray(v, float)
            med, lo, hi = median_interval(np.abs(v))
            print(f"{rep:8s} {k:12s} {med:12.3f} [{lo:.3f}, {hi:.3f}] {np.median(v):+10.3f} {v.size:4d}", flush=True)


if __name__ == "__main__":
    main()
