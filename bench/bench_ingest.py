"""Ingest time and peak memory of the WAHRSIS 3/4 pair at full size, per fusion method.

Each run is a fresh process (``allsky ingest`` through ``synth.cli``), so its peak
resident memory (``ru_maxrss`` of the child) is that of one ingest. Prints a table.

    python bench/bench_ingest.py [--images ../shared/real/wahrsis] [--methods none,mertens,debevec]
"""

from __future__ import annotations

import argparse
import os
import pathlib
import resource
import subprocess
import sys
import tempfile
import time
import tomllib

REPO = pathlib.Path(__file__).resolve().parents[1]
CAMPAIGN = REPO / "scenes" / "campaigns" / "wahrsis.toml"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", default=str(REPO / ".." / "shared" / "real" / "wahrsis"))
    ap.add_argument("--methods", default="none,mertens,debevec")
    args = ap.parse_args()
    import tomli_w

    base = tomllib.loads(CAMPAIGN.read_text())
    print(f"{'fuse':<9} {'wall [s]':>9} {'peak RSS [MiB]':>15}")
    with tempfile.TemporaryDirectory() as tmp:
        for method in args.methods.split(","):
            camp = pathlib.Path(tmp) / f"{method}.toml"
            camp.write_text(tomli_w.dumps({**base, "fuse": method}))
            out = pathlib.Path(tmp) / f"out-{method}"
            cmd = [sys.executable, "-m", "synth.cli", "ingest", str(camp), "--images", args.images,
                   "--out", str(out), "--no-progress"]
            before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
            t0 = time.perf_counter()
            subprocess.run(cmd, cwd=REPO, check=True, capture_output=True, env={**os.environ, "PYTHONPATH": str(REPO)})
            wall = time.perf_counter() - t0
            peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # max over the children so far
            note = "" if peak > before else " (<= an earlier run)"
            print(f"{method:<9} {wall:9.1f} {peak / 1024:15.0f}{note}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
