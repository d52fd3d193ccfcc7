"""Is there texture on the rendered cloud bases for a dense matcher to lock on? (renderer diagnostic)

A dense plane sweep (ZNCC of both images reprojected onto horizontal planes)
measures the base without the outline's rise above it (``bench_frontier.py``)
only if the base itself carries texture. This script asks the renders
directly, with the truth choosing the pixels (a diagnostic of the renderer,
not an estimator): on the render directories of ``bench/bench_geometry.py``
it takes camera A's pixels whose true ray hits the cloud within 1 % of the
base height of its lowest point (``truth/frame_000.npz``: ``cloud_id``,
``position_enu_m``), reprojects B's grey image onto A's pixels through the
plane at heights 0.85-1.15 x the true base, and prints the mean 7 x 7 ZNCC
over those base pixels and over all the cloud's pixels: where it peaks, its
peak value, and its value at the truth and at +-6 %.

Run ``.venv/bin/python bench/bench_base_texture.py DIR [DIR ...]`` on render
directories (e.g. ``/tmp/geo/equidistant_volume_512_16`` after
``bench_geometry.py --out /tmp/geo --size 512``); a few seconds per directory.

Last measured (base_rounding 1, the default then; 512 px, 16 spp, noise, the benchmark clouds, 4 projections x
surface / volume, 24 clouds): over the base pixels the ZNCC is 0.04-0.24 at
its peak and peaks anywhere from -4 % to +15 % of the height; at the truth it
is -0.02 to 0.24, barely above its value 6 % off. The bases carry no texture
to match (the surface clouds' flat bases are evenly shaded; the volume clouds'
density noise is lost in the path-tracing noise). Over all cloud pixels the
ZNCC peaks at +5 to +15 % (0.06-0.37): the sides dominate, which is why the
plane sweep's ``target="base"`` reads +10-15 % high.

With a patterned skin (``bench_geometry.py --rep surface --texture 0.3``,
256 px, the 12 bench clouds) the base pixels' ZNCC peaks within 4 % of the
truth on 10 of 12 clouds (+12 % and -14 % on the other two), at 0.19-0.38.
"""

from __future__ import annotations

import pathlib
import sys

import cv2
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import bench_geometry as bg  # noqa: E402
from allsky_core import Camera  # noqa: E402
from allsky_core.geometry.planesweep import zncc_map  # noqa: E402

#: ZNCC window [px].
WINDOW = 7
#: Heights tried, relative to the true base height above station A [-].
RELATIVE_HEIGHTS = np.linspace(0.85, 1.15, 31)


def grey(img):
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32)


def zncc_on(a, b):
    """:func:`allsky_core.geometry.planesweep.zncc_map` of ``a`` and ``b``, NaN where ``b`` has no data [-]."""
    z, _, _ = zncc_map(a, np.nan_to_num(b).astype(np.float32), WINDOW)
    return np.where(np.isfinite(b), z, np.nan)


def run(rd: pathlib.Path):
    oa, ta, ia, na = bg.load_station(rd, "A")
    _, tb, ib, _ = bg.load_station(rd, "B")
    ca, cb = Camera.from_dict(ta["camera"]), Camera.from_dict(tb["camera"])
    a_enu, b_enu = np.array(ta["position_enu_m"]), np.array(tb["position_enu_m"])
    ga, gb = grey(ia), grey(ib)
    dirs, valid = ca.unproject(ca.lens.pixel_grid())
    up = np.where(dirs[..., 2] > 1e-6, dirs[..., 2], np.nan)
    cid, hit = na["cloud_id"], na["position_enu_m"]
    for c in ta["frames"][0]["clouds"]:
        m = (cid == c["id"]) & valid
        if m.sum() < 50:
            continue
        z_low = float(np.nanmin(np.where(m, hit[..., 2], np.inf)))
        base = m & (hit[..., 2] < z_low + 0.01 * c["base_altitude_m"])
        h_true = z_low - a_enu[2]
        zb, za = [], []
        for h in RELATIVE_HEIGHTS * h_true:
            p = dirs * (h / up)[..., None] + a_enu - b_enu
            uv, _ = cb.project(p.reshape(-1, 3))
            uv = uv.reshape(p.shape[:2] + (2,)).astype(np.float32)
            wb = cv2.remap(gb, uv[..., 0], uv[..., 1], cv2.INTER_LINEAR, borderValue=np.nan)
            z = zncc_on(ga, wb)
            zb.append(float(np.nanmean(z[base])))
            za.append(float(np.nanmean(z[m])))
        i_truth = int(np.argmin(np.abs(RELATIVE_HEIGHTS - 1.0)))
        i6 = [int(np.argmin(np.abs(RELATIVE_HEIGHTS - r))) for r in (0.94, 1.06)]
        ib_, ia_ = int(np.nanargmax(zb)), int(np.nanargmax(za))
        print(f"{rd.name:30s} base {c['base_altitude_m']:5.0f} m: {int(base.sum()):4d} base px; ZNCC over them peaks at "
              f"{RELATIVE_HEIGHTS[ib_] - 1:+.3f} ({zb[ib_]:.2f}; at the truth {zb[i_truth]:.2f}, at -/+6 % "
              f"{zb[i6[0]]:.2f}/{zb[i6[1]]:.2f}); over all {int(m.sum())} cloud px at {RELATIVE_HEIGHTS[ia_] - 1:+.3f} "
              f"({za[ia_]:.2f})", flush=True)


def main(argv):
    if not argv:
        raise SystemExit(__doc__.split("\n\n")[2])
    for d in argv:
        run(pathlib.Path(d))


if __name__ == "__main__":
    main(sys.argv[1:])
