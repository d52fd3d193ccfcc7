"""Study report and results table from case records (no rendering)."""

import json

import pandas as pd

from synth.harness.report import summary_table, write_study_report
from synth.harness.results import rebuild_results
from synth.harness.study import Case, StudySpec


def _score(q, est, truth, em=("cloud_base", "plane_sweep"), zen=30.0):
    err = est - truth
    return {"estimator": em[0], "method": em[1], "quantity": q, "station": "A+B", "cloud": "A:1", "frame": 0,
            "status": "ok", "estimate": est, "truth": truth, "error": err, "abs_error": abs(err),
            "rel_error": err / truth, "uncertainty": 10.0, "covered": abs(err) < 20, "z_score": err / 10,
            "true_cloud": 1, "association": "pixel", "zenith_deg": zen, "definition": None, "reason": None}


def _cases(tmp_path, factor):
    out = tmp_path / "study"
    cases = []
    for i, v in enumerate((100, 500)):
        cid = f"b{v}-x"
        d = out / "cases" / cid
        d.mkdir(parents=True)
        scores = [_score("cloud_base_altitude_m", 1000 + v / 10, 1000), _score("distance_per_height", 1.1, 1.0,
                                                                             ("calibration", "thesis")),
                  {**_score("cloud_top_altitude_m", 0, 1), "status": "failed", "error": None,
                   "reason": "NoDetectionError: no side"}]
        rec = {"case_id": cid, "index": i, "values": {factor: v}, "status": "ok", "reason": None,
               "timing_s": {"render_s": 1.0, "estimate_s": 2.0, "score_s": 0.1}, "peak_rss_mb": 400.0,
               "pid": 1, "drjit_threads": 1, "scores": scores}
        (d / "case.json").write_text(json.dumps(rec))
        (d / "done.json").write_text(json.dumps({"case_id": cid, "run": "r"}))
        cases.append(Case(i, cid, {factor: v}, {}, {}))
    spec = StudySpec("t", "A test study.", {}, "inline", {}, {}, {}, {factor: [100, 500]})
    return out, spec, cases


def test_report_without_a_lens_factor(tmp_path):
    out, spec, cases = _cases(tmp_path, "baseline_m")
    csv = rebuild_results(out, cases)
    df = pd.read_csv(csv)
    assert len(df) == 6 and set(df["baseline_m"]) == {100, 500}
    report = write_study_report(out, spec, cases).read_text()
    assert "Error vs baseline" in report and "figures/error_vs_baseline.png" in report
    assert "Distance bias" in report and "Estimators that failed" in report and "no side" in report
    assert (out / "figures" / "error_vs_baseline.png").is_file()


def test_summary_median_and_p95():
    df = pd.DataFrame([_score("cloud_base_altitude_m", 1000 + e, 1000) for e in range(0, 101, 10)])
    df["projection"] = "equidistant"
    s = summary_table(df)
    row = s.iloc[0]
    assert row["n"] == 11 and row["median_abs_error"] == 50 and row["p95_abs_error"] == 95
    assert row["median_abs_rel_error_pct"] == 5.0
