"""Volume-cloud optics: scattering orders, render cost, the denoiser, and our sensor against ``volpath``.

Parts (``--part``, all by default):

``convergence``
    One cumulus (base 1200 m, top 1900 m, 800 m wide) 1500 m north of a station, sun at 40 deg zenith
    in the south, one frame through the 190 deg fisheye at ``--size`` px, ``--spp`` samples.
    For bulk optics (the old volumes) and microphysical optics (adiabatic LWC, Mie phase) the
    mean linear radiance (luminance, Rec. 709 weights) of the cloud's base (truth first hit on
    the flat base) and of its side (first hit more than 150 m above the base) against
    ``max_depth``, as a fraction of the deepest one's.
``cost``
    CPU seconds (process time, all of Dr.Jit's threads) of one frame of the default scene's
    station A (six cumulus), old volumes against new, at ``--cost-sizes``; each in its own process.
``denoise``
    Equal-error speed-up of the OIDN denoiser: a converged reference (``--ref-spp``) and renders at
    increasing spp, raw and denoised; the radiance error (relative RMS over the image circle) and
    the cloud-edge shift (truth mask edges against edges of the rendered radiance, thresholded).
``volpath``
    The same rays through our ``allsky_fisheye`` sensor and Mitsuba's own ``perspective`` sensor:
    a 60 deg rectilinear ``allsky`` camera (our plugin's rectilinear projection) and a
    ``perspective`` sensor of the same field of view looking at the same volume cloud; ratio of
    mean radiance and of render time.

Usage: ``python bench/bench_cloud_optics.py [--part convergence,cost,denoise,volpath] [--json OUT]``.
Timings on a loaded shared machine are noisy: CPU time is reported, and ratios within one run.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LUMA = np.array([0.2126, 0.7152, 0.0722])


def one_cloud_scene(optics: str, max_depth: int, size: int, spp: int, micro: dict | None = None) -> dict:
    """The convergence scene: one cumulus north of the station, the sun in the south at 40 deg."""
    render = {"size": size, "spp": spp, "seed": 3, "max_depth": int(max_depth), "representation": "volume"}
    if optics == "microphysical":
        render["cloud_optics"] = "microphysical"
        if micro:
            render["microphysics"] = micro
    return {
        "name": f"optics_{optics}_{max_depth}",
        "site": {"latitude_deg": 53.28, "longitude_deg": -9.06, "altitude_m": 20.0},
        "time": {"utc": "2026-06-21T10:30:00Z", "sun": {"zenith_deg": 40.0, "azimuth_deg": 180.0}},
        "stations": [{"name": "A", "enu_m": [0.0, 0.0, 2.0],
                      "camera": {"projection": "equidistant", "fov_deg": 190.0, "size": size}}],
        "clouds": [{"type": "cumulus", "centre_enu_m": [0.0, 1500.0], "base_altitude_m": 1200.0,
                    "top_altitude_m": 1900.0, "width_m": 800.0, "seed": 1}],
        "render": render,
    }


def _render(scene: dict, out: pathlib.Path):
    from synth.render import render_scene  # noqa: PLC0415

    t = time.process_time()
    render_scene(scene, out, progress=False)
    return time.process_time() - t


def _load(out: pathlib.Path):
    from allsky_core.io import read_exr  # noqa: PLC0415

    rad = np.asarray(read_exr(out / "A" / "frame_000.exr"), float)[..., :3]
    t = np.load(out / "A" / "truth" / "frame_000.npz")
    return rad, t


def base_side_masks(truth, base_z_enu: float, side_above_m: float = 150.0):
    cid = truth["cloud_id"]
    z = truth["position_enu_m"][..., 2]
    cloud = cid > 0
    base = cloud & (np.abs(z - base_z_enu) < 1.0)
    side = cloud & (z > base_z_enu + side_above_m)
    return base, side


def part_convergence(args) -> dict:
    depths = [int(d) for d in args.depths.split(",")]
    out = {}
    base_z = 1200.0 - 20.0
    for optics in ("bulk", "microphysical"):
        rows = []
        for md in depths:
            with tempfile.TemporaryDirectory() as td:
                rd = pathlib.Path(td) / "r"
                cpu = _render(one_cloud_scene(optics, md, args.size, args.spp), rd)
                rad, t = _load(rd)
            b, s = base_side_masks(t, base_z)
            lum = rad @ LUMA
            rows.append({"max_depth": md, "cpu_s": round(cpu, 2), "base": float(lum[b].mean()),
                         "side": float(lum[s].mean()), "base_px": int(b.sum()), "side_px": int(s.sum())})
            print(f"{optics:14s} max_depth {md:4d}: base {rows[-1]['base']:.4f} side {rows[-1]['side']:.4f} "
                  f"({rows[-1]['base_px']}/{rows[-1]['side_px']} px) cpu {cpu:.1f} s", flush=True)
        ref = rows[-1]
        for r in rows:
            r["base_rel"] = r["base"] / ref["base"]
            r["side_rel"] = r["side"] / ref["side"]
        out[optics] = rows
    return out


COST_CHILD = r"""
import json, sys, time, tempfile, pathlib
from synth.backend import init_mitsuba
init_mitsuba()
from synth.render import render_scene
from synth.scene import load_scene
cfg = json.loads(sys.argv[1])
d = load_scene("default").model_dump(mode="json")
d["stations"] = d["stations"][:1]
d["render"].update(cfg["render"])
out = pathlib.Path(tempfile.mkdtemp()) / "r"
t = time.process_time(); w = time.perf_counter()
render_scene(load_scene(d), out, size=cfg["size"], progress=False)
print(json.dumps({"cpu_s": time.process_time() - t, "wall_s": time.perf_counter() - w}))
"""


def part_cost(args) -> dict:
    rows = []
    configs = [
        ("old volumes (bulk, similarity g 0.5, max_depth 64)", {"spp": args.cost_spp, "max_depth": 64}),
        (f"new volumes (microphysical, Mie, max_depth {args.micro_depth})",
         {"spp": args.cost_spp, "max_depth": args.micro_depth, "cloud_optics": "microphysical"}),
        (f"new volumes, denoised (microphysical, max_depth {args.micro_depth})",
         {"spp": args.cost_spp, "max_depth": args.micro_depth, "cloud_optics": "microphysical", "denoise": True}),
    ]
    for size in [int(s) for s in args.cost_sizes.split(",")]:
        for label, render in configs:
            p = subprocess.run([sys.executable, "-c", COST_CHILD, json.dumps({"size": size, "render": render})],
                               capture_output=True, text=True, cwd=ROOT)
            if p.returncode != 0:
                raise SystemExit(f"cost {label} {size}: failed\n{p.stderr[-2000:]}")
            r = json.loads(p.stdout.strip().splitlines()[-1])
            rows.append({"label": label, "size": size, "spp": args.cost_spp, **r})
            print(f"{size:5d} px {args.cost_spp} spp  {label:60s} cpu {r['cpu_s']:7.1f} s  wall {r['wall_s']:7.1f} s",
                  flush=True)
    return {"rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="convergence,cost,denoise,volpath")
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--depths", default="8,16,32,64,128,256,512")
    ap.add_argument("--cost-sizes", default="256,512")
    ap.add_argument("--cost-spp", type=int, default=16)
    ap.add_argument("--micro-depth", type=int, default=256)
    ap.add_argument("--json", type=pathlib.Path)
    args = ap.parse_args(argv)
    parts = args.part.split(",")
    res = {"args": {k: (str(v) if isinstance(v, pathlib.Path) else v) for k, v in vars(args).items()}}
    for p in parts:
        res[p] = globals()[f"part_{p}"](args)
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
