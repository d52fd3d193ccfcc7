"""Coverage and rms z of the calibration records, per quantity x method x lens, on finished study runs.

Re-runs only the calibration stages (calibration, partner heading, integrity) of the pipeline on the
renders of finished integrity-study runs (read-only: nothing is written into the run folders) and
scores the records against the cases' truth. With ``--baseline`` the scored records of the runs'
``results.parquet`` are tabulated instead (the calibration as it was when the runs were made).

    PYTHONPATH=$PWD nice -n 10 python bench/bench_calibration_intervals.py \
        /work/runs/integrity-reporting{3,4,5} --out /tmp/calq_after.csv

Coverage is the share of truths within the record's 95 % interval; rms z is sqrt(mean z^2).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
from pathlib import Path

import numpy as np
import pandas as pd

STAGES = ("calibration", "partner_heading", "integrity")


def _lenses(case_dir: Path) -> dict:
    out = {}
    for obs in sorted((case_dir / "render").glob("*/observation.json")):
        d = json.loads(obs.read_text())
        out[d["station"]] = f"{d['lens']['projection']}{d['lens']['fov_deg']:g}"
    return out


def _one(case_dir: str) -> list:
    from allsky_core.pipeline.estimate import estimate_scene
    from allsky_core.pipeline.observation import load_observation
    from synth.harness.score import read_station_positions, score_estimates
    from synth.harness.truth import load_truth

    case_dir = Path(case_dir)
    render = case_dir / "render"
    try:
        doc = estimate_scene(load_observation(render), stages=STAGES)
        scores = score_estimates(doc, load_truth(render), read_station_positions(render))
    except Exception as exc:  # noqa: BLE001 (reported, not hidden)
        print(f"{case_dir.name}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return []
    lenses = _lenses(case_dir)
    rows = []
    for r, s in zip(doc["records"], scores):
        if s.get("estimator") != "calibration":
            continue
        d = r.get("diagnostics") or {}
        rows.append({"case_id": case_dir.name, "run": case_dir.parent.parent.name, "station": s["station"],
                     "lens": lenses.get(s["station"]), "method": s["method"], "quantity": s["quantity"],
                     "estimate": s.get("estimate"), "truth": s.get("truth"), "error": s.get("error"),
                     "uncertainty": s.get("uncertainty"), "z_score": s.get("z_score"),
                     "interval_claimed": s.get("interval_claimed"), "status": s.get("status"),
                     "probe_zenith_deg": d.get("probe_zenith_deg"),
                     "heading_source": d.get("heading_source"), "tilt_source": d.get("tilt_source"),
                     "model_error": json.dumps(d.get("model_error")) if d.get("model_error") else None})
    return rows


def baseline(runs) -> pd.DataFrame:
    frames = []
    for run in runs:
        run = Path(run)
        d = pd.read_parquet(run / "results.parquet")
        d = d[d.estimator == "calibration"].copy()
        lens = {}
        for case in sorted((run / "cases").iterdir()):
            for st, ln in _lenses(case).items():
                lens[(case.name, st)] = ln
        d["lens"] = [lens.get((c, s)) for c, s in zip(d.case_id, d.station)]
        d["run"] = run.name
        frames.append(d)
    return pd.concat(frames, ignore_index=True)


def table(d: pd.DataFrame, by=("quantity", "method", "lens")) -> pd.DataFrame:
    d = d[(d.interval_claimed == True) & d.z_score.notna()]  # noqa: E712
    g = d.groupby(list(by))
    t = pd.DataFrame({"n": g.size(),
                      "coverage": g.z_score.apply(lambda z: float(np.mean(np.abs(z) <= 1.959964))),
                      "rms_z": g.z_score.apply(lambda z: float(math.sqrt(np.mean(np.square(z)))))})
    return t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--baseline", action="store_true", help="tabulate the runs' results.parquet instead")
    ap.add_argument("--out", help="write the per-record rows (csv)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--limit", type=int, default=None, help="first N cases of each run")
    a = ap.parse_args(argv)
    if a.baseline:
        d = baseline(a.runs)
    else:
        cases = []
        for run in a.runs:
            cs = sorted((Path(run) / "cases").iterdir())
            cases += [str(c) for c in cs[: a.limit]]
        with mp.get_context("fork").Pool(a.jobs) as pool:
            rows = [r for rs in pool.imap_unordered(_one, cases) for r in rs]
        d = pd.DataFrame(rows)
    if a.out:
        d.to_csv(a.out, index=False)
    pd.set_option("display.width", 200, "display.max_rows", 500)
    print(table(d, ("quantity", "method")).round(3).to_string())
    print()
    print(table(d).round(3).to_string())


if __name__ == "__main__":
    main()
