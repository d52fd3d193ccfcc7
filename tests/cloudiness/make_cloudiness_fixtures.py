"""Render the small sky images the cloudiness tests score against (run once; outputs are committed).

    .venv/bin/python tests/cloudiness/make_cloudiness_fixtures.py [--only NAME] [--size 128]

The committed set: the default run (128 px) and ``--size 256 --only broken`` plus
``--size 256 --only clearlib`` (broken skies and their library at 256 px).

Each case is the ``default`` scene (site, 2026-06-21 10:30 UTC, sun at about
35 deg zenith, in view) reduced to station A, with one of four skies and one
of the four fisheye projections, rendered by :func:`synth.render.render_scene`
at 128 px (64 spp for volumes, 32 for surfaces), with the clouds as volumes
(the default) and as opaque surfaces. The overcast layer is a 20 km wide
cumulus 900-1500 m with extinction 0.01 /m (optical depth about 6). Only what the tests read is kept: ``observation.json``,
``frame_000.png``, ``truth/truth.json`` and ``truth/frame_000.npz`` with
``cloud_id`` alone.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import tempfile
import time

import numpy as np

DATA = pathlib.Path(__file__).parent / "data" / "rendered"
SIZE = 128
#: Samples per pixel: volumes are noisier than surfaces.
SPP = {"volume": 64, "surface": 32}
PROJECTIONS = {"equidistant": 190.0, "equisolid": 190.0, "orthographic": 180.0, "stereographic": 190.0}
SKIES = ("clear", "partly", "broken", "overcast", "clearlib")
#: ``clearlib``: a clear-sky library entry for the csl method: clear, 20 minutes
#: earlier (sun a few degrees away), other render and noise seeds than every case.
LIBRARY_UTC = "2026-06-21T10:10:00Z"
REPRESENTATIONS = ("volume", "surface")


def scene_dict(sky: str, projection: str, representation: str, size: int = SIZE) -> dict:
    from synth.scene import load_scene

    s = load_scene("default").model_dump(mode="json", exclude_none=True)
    s["name"] = f"cloudiness_{sky}_{projection}_{representation}"
    st = s["stations"][0]
    st["camera"].update(projection=projection, fov_deg=PROJECTIONS[projection])
    s["stations"] = [st]
    s["wind"] = None
    s.pop("wind")
    s["render"].update(representation=representation, spp=SPP[representation], size=size)
    if sky == "clear":
        s["clouds"] = []
    elif sky == "clearlib":
        s["clouds"] = []
        s["time"] = {"utc": LIBRARY_UTC}
        s["render"]["seed"] = 101
        st["sensor"]["noise_seed"] = 111
    elif sky == "broken":
        s["clouds"] = [{"type": "field", "cloud_fraction": 0.45, "base_altitude_m": [900.0, 1400.0],
                        "thickness_m": [400.0, 900.0], "width_m": [500.0, 1200.0], "extent_m": 7000.0, "seed": 7}]
    elif sky == "overcast":
        s["clouds"] = [{"type": "cumulus", "centre_enu_m": [0.0, 0.0], "base_altitude_m": 900.0,
                        "top_altitude_m": 1500.0, "width_m": 20000.0, "seed": 9}]
        # A 600 m layer of optical depth about 6: at the default extinction (0.05 /m,
        # optical depth 30) 64 spp leave the underside black with fireflies.
        s["render"]["cloud_extinction_per_m"] = 0.01
    return s


def trim(src: pathlib.Path, dst: pathlib.Path) -> None:
    st = next(p.parent for p in src.glob("*/observation.json"))
    out = dst / st.name
    (out / "truth").mkdir(parents=True, exist_ok=True)
    shutil.copy2(st / "observation.json", out / "observation.json")
    shutil.copy2(st / "frame_000.png", out / "frame_000.png")
    shutil.copy2(st / "truth" / "truth.json", out / "truth" / "truth.json")
    cid = np.load(st / "truth" / "frame_000.npz")["cloud_id"]
    np.savez_compressed(out / "truth" / "frame_000.npz", cloud_id=cid)


def main(argv=None) -> int:
    from synth.render import render_scene

    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default=None, help="substring of the case names to render")
    ap.add_argument("--size", type=int, default=SIZE, help="image size [px]; other than 128 adds _<size> to the names")
    args = ap.parse_args(argv)
    for rep in REPRESENTATIONS:
        for sky in SKIES:
            for proj in PROJECTIONS:
                suffix = "" if args.size == SIZE else f"_{args.size}"
                name = f"{rep}/{sky}_{proj}{suffix}"
                if args.only and args.only not in name:
                    continue
                t0 = time.time()
                with tempfile.TemporaryDirectory() as tmp:
                    d = render_scene(scene_dict(sky, proj, rep, args.size), pathlib.Path(tmp) / "r", progress=False)
                    dst = DATA / name
                    if dst.exists():
                        shutil.rmtree(dst)
                    trim(d, dst)
                truth = json.loads((dst / "A" / "truth" / "truth.json").read_text())
                cf = truth["frames"][0]["cloud_fraction"]
                print(f"{name:32s} {time.time() - t0:6.1f} s  truth solid-angle CF {cf['solid_angle']:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
