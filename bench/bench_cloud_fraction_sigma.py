"""Coverage of the cloud-fraction sigma on finished integrity-study runs (read-only), by run, definition,
true cloud fraction and lens; and where the segmentation's errors lie against the mask's edge rings.

    .venv/bin/python bench/bench_cloud_fraction_sigma.py RUN_DIR [RUN_DIR ...] [--limit N] [--out FILE]

For every case of each run (``RUN_DIR/cases/<id>/render``) the pipeline's stages up to
``cloudiness``, and ``integrity``, run again on the stored render with this checkout's code (the
study's options: ``method = "auto"``, no compared segmentations), and the cloudiness records are
scored against the render's truth (``synth.harness.score``). Printed: how many records claim no
interval; over those that do: records, share of their 95 % intervals that hold the truth, rms z,
mean z, median sigma, rms error; then, over all frames, how many of the segmentation's
missed-cloud pixels lie in the outer edge ring (clear pixels next to the mask) and how many of its
false-cloud pixels in the inner ring (cloudy pixels next to clear), and in how many frames the
pixel-count error leaves the rings' bounds (``allsky_core.cloudiness.fraction``).
Nothing is written into the run directories; ``--out`` writes the scored records (parquet).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

STAGES = ("calibration", "partner_heading", "pair_heading", "segmentation", "cloud_base_two_camera",
          "cloud_base_one_camera", "cloud_base_network", "cloudiness", "integrity")


def _rings(res, cloud_id):
    from scipy import ndimage  # noqa: PLC0415

    four = ndimage.generate_binary_structure(2, 1)
    valid = res.masks.valid & (cloud_id >= 0)
    cl = res.segmentation.cloud & valid
    clear = valid & ~cl
    truth = cloud_id > 0
    outer = clear & ndimage.binary_dilation(cl, four)
    inner = cl & ndimage.binary_dilation(clear, four)
    fn, fp = clear & truth, cl & ~truth
    err = int(fp.sum()) - int(fn.sum())
    # how far into its side's bound the error reaches (bench_realism.py's "labelled error / its
    # side's doubt bound", here on every scored pixel), on the pixel count and the edge rings
    bound = int(outer.sum()) if err < 0 else int(inner.sum())
    position = abs(err) / bound if bound else (0.0 if err == 0 else math.inf)
    return dict(fn_outer=int((fn & outer).sum()), fn=int(fn.sum()), fp_inner=int((fp & inner).sum()),
                fp=int(fp.sum()), outside_bounds=err < -int(outer.sum()) or err > int(inner.sum()),
                position=position)


def run_case(render_dir):
    from allsky_core.pipeline import EstimateOptions, estimate_scene  # noqa: PLC0415
    from allsky_core.pipeline.observation import load_observation  # noqa: PLC0415
    from synth.harness.score import read_station_positions, score_estimates  # noqa: PLC0415
    from synth.harness.truth import load_truth  # noqa: PLC0415

    art = {}
    doc = estimate_scene(load_observation(render_dir), EstimateOptions(method="auto", compare_segmentations=()),
                         artifacts=art, stages=STAGES)
    recs = [r for r in doc["records"] if r["estimator"] == "cloudiness"]
    truth = load_truth(render_dir)
    scores = score_estimates({**doc, "records": recs}, truth, read_station_positions(render_dir))
    lens = {s: json.loads((render_dir / s / "truth" / "truth.json").read_text())["camera"]["lens"]["projection"]
            for s in truth}
    for s in scores:
        s["lens"] = lens.get(str(s["station"]).split("+")[0])
    rings = [_rings(res, truth[st].arrays(fr)["cloud_id"]) for (st, fr), res in art.get("cloudiness", {}).items()]
    return scores, rings


def _table(df, by):
    import pandas as pd  # noqa: PLC0415

    def one(g):
        z = g.z_score.astype(float)
        return pd.Series(dict(n=len(g), coverage_pct=100 * g.covered.astype(bool).mean(), rms_z=np.sqrt((z**2).mean()),
                              mean_z=z.mean(), median_sigma=g.uncertainty.median(),
                              rms_error=np.sqrt((g.error.astype(float) ** 2).mean())))

    return df.groupby(by, observed=True).apply(one).round(3).to_string()


def main(argv=None) -> int:
    import pandas as pd  # noqa: PLC0415

    from allsky_core.errors import InputError  # noqa: PLC0415

    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", help="finished study run directories (with cases/)")
    ap.add_argument("--limit", type=int, default=None, help="first N cases of each run only")
    ap.add_argument("--out", default=None, help="parquet file for the scored records")
    args = ap.parse_args(argv)
    rows, rings = [], []
    for run in args.runs:
        cases = sorted(p for p in (pathlib.Path(run) / "cases").glob("*/render") if p.is_dir())
        if not cases:
            raise InputError(f"{run}: no cases/<id>/render directories; expected a finished study run")
        for rd in cases[: args.limit]:
            scores, r = run_case(rd)
            rows += [{**s, "run": pathlib.Path(run).name, "case_id": rd.parent.name} for s in scores]
            rings += r
    df = pd.DataFrame(rows)
    df = df[(df.status == "ok") & df.z_score.notna()].copy()
    claimed = df.interval_claimed.astype(bool)
    print(f"{int((~claimed).sum())} of {len(df)} records claim no interval (more than half of the sky in doubt)\n")
    df = df[claimed]
    df["true_fraction"] = pd.cut(df.truth.astype(float), [-0.001, 0.05, 0.15, 0.30, 1.0],
                                 labels=["<0.05", "0.05-0.15", "0.15-0.30", ">0.30"])
    for by in ("run", "definition", "true_fraction", "lens"):
        print(f"-- by {by}\n{_table(df, by)}\n")
    fn, fp = sum(r["fn"] for r in rings), sum(r["fp"] for r in rings)
    print(f"missed cloud in the outer ring: {sum(r['fn_outer'] for r in rings)} of {fn} px; "
          f"false cloud in the inner ring: {sum(r['fp_inner'] for r in rings)} of {fp} px; "
          f"pixel-count error outside the rings' bounds in {sum(r['outside_bounds'] for r in rings)} of {len(rings)} frames")
    pos = np.array([r["position"] for r in rings], float)
    print("error / its side's bound (edge rings, pixel count): median {:.2f}, 90th percentile {:.2f}, max {:.2f}; "
          "above 0.5 in {} of {} frames".format(*np.percentile(pos, [50, 90, 100]), int((pos > 0.5).sum()), len(pos)))
    if args.out:
        from allsky_core.pipeline.io import atomic_write_bytes  # noqa: PLC0415

        keep = [c for c in ("run", "case_id", "station", "lens", "definition", "estimate", "truth", "error",
                            "uncertainty", "z_score") if c in df]
        atomic_write_bytes(args.out, df[keep].to_parquet())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
