"""Render cost: surface vs volume clouds, and the demo pair at 512 px.

Each configuration runs in its own Python process so that its peak resident
memory (``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss``, which includes
Dr.Jit's and Mitsuba's native allocations, unlike tracemalloc) is its own.

Usage: ``python bench/bench_render.py [--quick]`` (``--quick`` skips the 512 px pair).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

CHILD = r"""
import json, sys, time, tempfile, pathlib
from synth.backend import init_mitsuba
init_mitsuba()
from synth.render import render_scene
from synth.scene import load_scene
cfg = json.loads(sys.argv[1])
scene = load_scene(cfg["scene"], **cfg.get("overrides", {}))
out = pathlib.Path(tempfile.mkdtemp()) / "r"
t = time.perf_counter()
render_scene(scene, out, size=cfg.get("size"), spp=cfg.get("spp"), stations=cfg.get("stations"), progress=False)
print(json.dumps({"seconds": time.perf_counter() - t}))
"""


def run(cfg: dict) -> dict:
    t0 = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    p = subprocess.run([sys.executable, "-c", CHILD, json.dumps(cfg)], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"configuration {cfg} failed:\n{p.stderr[-2000:]}")
    maxrss_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    render_s = json.loads(p.stdout.strip().splitlines()[-1])["seconds"]
    # ru_maxrss of RUSAGE_CHILDREN is the largest child so far: run the configurations
    # from the smallest to the largest so that each figure is its own.
    return {"render_s": render_s, "process_s": wall, "peak_rss_mib": max(maxrss_kib, before) / 1024.0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 512 px demo pair")
    args = ap.parse_args(argv)
    configs = [
        ("surface clouds, default scene, 1 station, 256 px, 32 spp",
         {"scene": "default", "size": 256, "spp": 32, "stations": ["A"], "overrides": {"representation": "surface"}}),
        ("volume clouds,  default scene, 1 station, 256 px, 32 spp",
         {"scene": "default", "size": 256, "spp": 32, "stations": ["A"], "overrides": {"representation": "volume"}}),
    ]
    if not args.quick:
        configs.append(("demo pair (default scene as committed), 2 stations, 512 px", {"scene": "default", "size": 512}))
    print(f"cpu cores visible: {os.cpu_count()}")
    print(f"{'configuration':<62} {'render s':>9} {'process s':>10} {'peak RSS MiB':>13}")
    for label, cfg in configs:
        r = run(cfg)
        print(f"{label:<62} {r['render_s']:9.1f} {r['process_s']:10.1f} {r['peak_rss_mib']:13.0f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
