"""Stereo base and top heights on bulk against microphysical volume clouds, the same scene and rays.

``scenes/microphysical.toml`` (two stations 500 m apart, six cumulus, bases 1000-2000 m) is rendered
twice at ``--size`` px and ``--spp`` samples, denoised: as it is (adiabatic liquid water, droplet
sizes, Mie phase function) and with ``render.cloud_optics = "bulk"`` (the old volumes: uniform
extinction peak, Henyey-Greenstein with the similarity relation, ``max_depth`` 16). Each render is
estimated (``allsky estimate``) and scored (``allsky score``); the script prints, per method, the
number of matched clouds and the median and spread of estimate - truth for cloud bases and tops.

Light scattered inside a cloud moves what a camera sees of it: for stereo cloud-top heights from
3-D radiative transfer, Loveridge and Di Girolamo (2025, AMT) report biases of -175 to +20 m with a
spread of 25-200 m. One scene is a handful of clouds: the figures are an indication, not a study.

Usage: ``python bench/bench_optics_heights.py [--size 256] [--spp 32] [--json OUT]``
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re
import subprocess
import sys
import tempfile

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
QUANTITIES = ("cloud_base_altitude_m", "cloud_top_altitude_m")


def _bulk_scene(text: str) -> str:
    """The microphysical scene with the old (bulk) volume optics."""
    text = re.sub(r'^cloud_optics = "microphysical"', 'cloud_optics = "bulk"', text, flags=re.M)
    text = re.sub(r"^max_depth = \d+", "max_depth = 16", text, flags=re.M)
    return re.sub(r"^\[render\.microphysics\].*\Z", "", text, flags=re.M | re.S)


def _run(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "synth.cli", *args], cwd=REPO, check=True,
                   stdout=subprocess.DEVNULL)


def _errors(score_path: pathlib.Path) -> dict:
    out: dict = {}
    for r in json.loads(score_path.read_text()):
        if (r.get("quantity") in QUANTITIES and r.get("estimator") in ("cloud_base", "cloud_top")
                and r.get("estimate") is not None and r.get("truth") is not None):
            out.setdefault(f"{r['method']}/{r['quantity']}", []).append(float(r["estimate"]) - float(r["truth"]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--spp", type=int, default=32)
    ap.add_argument("--json", type=pathlib.Path)
    a = ap.parse_args(argv)
    scene = (REPO / "scenes" / "microphysical.toml").read_text()
    results = {}
    with tempfile.TemporaryDirectory(prefix="optics-heights-") as tmp:
        tmp = pathlib.Path(tmp)
        for name, text in (("microphysical", scene), ("bulk", _bulk_scene(scene))):
            path = tmp / f"{name}.toml"
            path.write_text(text)
            out = tmp / f"render-{name}"
            _run("render", str(path), "--size", str(a.size), "--spp", str(a.spp), "--out", str(out))
            _run("estimate", str(out), "--no-progress")
            _run("score", str(out))
            results[name] = _errors(out / "score.json")
    print(f"{'method/quantity':48s} {'optics':14s} {'n':>3s} {'median':>8s} {'p16':>8s} {'p84':>8s}  [m]")
    rows = []
    for key in sorted({k for r in results.values() for k in r}):
        for name, res in results.items():
            e = np.asarray(res.get(key, []))
            row = {"quantity": key, "optics": name, "n": int(e.size)}
            if e.size:
                row.update(median_m=float(np.median(e)), p16_m=float(np.percentile(e, 16)),
                           p84_m=float(np.percentile(e, 84)))
                print(f"{key:48s} {name:14s} {e.size:3d} {row['median_m']:8.0f} {row['p16_m']:8.0f} {row['p84_m']:8.0f}")
            rows.append(row)
    if a.json:
        a.json.write_text(json.dumps({"size": a.size, "spp": a.spp, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
