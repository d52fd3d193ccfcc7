"""Study report and results table from case records (no rendering)."""

import json

import numpy as np
import pandas as pd
import pytest

from synth.harness.report import median_interval, summary_table, write_study_report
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


def test_summary_median_interval():
    # The bootstrap interval of the median holds the median, narrows as the records grow, and is
    # reported per group next to the median |relative error|.
    rng = np.random.default_rng(3)
    small, large = rng.normal(0.0, 1.0, 12), rng.normal(0.0, 1.0, 1200)
    m, lo, hi = median_interval(small)
    assert lo <= m <= hi and lo < hi
    _, lo2, hi2 = median_interval(large)
    assert hi2 - lo2 < 0.3 * (hi - lo)
    assert median_interval([np.nan, 2.0, np.nan]) == (2.0, 2.0, 2.0)
    assert all(np.isnan(x) for x in median_interval([]))
    df = pd.DataFrame([_score("cloud_base_altitude_m", 1000 + e, 1000) for e in range(0, 101, 10)])
    df["projection"] = "equidistant"
    lo_s, hi_s = map(float, summary_table(df).iloc[0]["median_abs_rel_error_ci95_pct"].split("-"))
    assert lo_s <= 5.0 <= hi_s and lo_s < hi_s


def _abs_score(q, est, truth, em):
    """A score record of a quantity without a relative error (heading, tilt, zenith pixel)."""
    return {**_score(q, est, truth + 1.0, em), "truth": truth, "error": est - truth, "abs_error": abs(est - truth),
            "rel_error": None}


def _mount_cases(tmp_path):
    """Two presets x two tilts; the level preset's tilt error is the true tilt, auto's a tenth of it."""
    out = tmp_path / "mount"
    cases = []
    for i, (preset, tilt) in enumerate([(p, t) for p in ("auto", "level") for t in (0.0, 3.0)]):
        cid = f"t{tilt:g}-{preset}"
        d = out / "cases" / cid
        d.mkdir(parents=True)
        k = 0.1 if preset == "auto" else 1.0
        base = 1000 + 40 * tilt * k
        scores = [_score("cloud_base_altitude_m", base, 1000),
                  _abs_score("tilt_deg", tilt * (1 - k), tilt, ("calibration", preset)),
                  _abs_score("zenith_u_px", 64 + tilt * k, 64.0, ("calibration", preset)),
                  {**_score("cloud_east_m", 0, 1), "status": "failed", "error": None, "rel_error": None}]
        rec = {"case_id": cid, "index": i, "values": {"method": preset, "tilt_deg": tilt}, "status": "ok",
               "estimate_options": {"method": preset}, "reason": None,
               "timing_s": {"render_s": 1.0, "estimate_s": 2.0, "score_s": 0.1}, "peak_rss_mb": 400.0,
               "pid": 1, "drjit_threads": 1, "scores": scores}
        (d / "case.json").write_text(json.dumps(rec))
        (d / "done.json").write_text(json.dumps({"case_id": cid, "run": "r"}))
        cases.append(Case(i, cid, {"method": preset, "tilt_deg": tilt}, {}, {"method": preset}))
    spec = StudySpec("m", "Mounting test.", {}, "inline", {}, {}, {}, {"method": ["auto", "level"],
                                                                         "tilt_deg": [0.0, 3.0]})
    return out, spec, cases


def test_method_factor_is_the_preset_column_and_tables_split_by_it(tmp_path):
    from synth.harness.report import factor_table
    from synth.harness.results import load_case_records, results_frame

    out, spec, cases = _mount_cases(tmp_path)
    df = results_frame(load_case_records(out, cases))
    assert set(df["preset"]) == {"auto", "level"}
    assert set(df["method"]) == {"plane_sweep", "auto", "level"}  # the estimators' own methods stay
    summ = summary_table(df)
    sweep = summ[summ["method"] == "plane_sweep"].set_index("preset")
    assert sweep.loc["auto", "n"] == 2 and sweep.loc["level", "n"] == 2
    assert sweep.loc["level", "median_abs_error"] == 60.0 and sweep.loc["auto", "median_abs_error"] == 6.0
    ft = factor_table(df, "tilt_deg").set_index(["quantity", "preset"])
    assert ft.loc[("cloud_base_altitude_m", "level"), "tilt_deg=3"] == pytest.approx(12.0)  # 120 m of 1000 m [%]
    assert ft.loc[("cloud_base_altitude_m", "auto"), "tilt_deg=3"] == pytest.approx(1.2)
    # heading/tilt have no relative error: |error| in degrees, both presets in one "calibration" row each
    assert ft.loc[("tilt_deg", "level"), "tilt_deg=3"] == 3.0 and ft.loc[("tilt_deg", "level"), "unit"] == "deg"
    assert ft.loc[("tilt_deg", "auto"), "tilt_deg=3"] == pytest.approx(0.3)
    assert set(ft.loc["tilt_deg"]["estimator/method"]) == {"calibration"}
    report = write_study_report(out, spec, cases).read_text()
    assert "## Error vs mounting error (tilt_deg)" in report and "| level |" in report
    assert (out / "figures" / "error_vs_tilt_deg.png").is_file()


def test_panels_without_data_are_left_out():
    from synth.harness.report import _metric, _panels

    df = pd.DataFrame([{**_score("zenith_u_px", 64.5, 64.0, ("calibration", "auto")), "rel_error": None},
                       _score("cloud_base_altitude_m", 1100, 1000),
                       {**_score("cloud_east_m", 0, 1), "error": None, "rel_error": None}])
    df["rel_error"] = pd.to_numeric(df["rel_error"])
    df["error"] = pd.to_numeric(df["error"])
    m = _metric(df)
    # the zenith pixel has no relative error: its |error| [px], not NaN (which left its panel empty)
    assert m.iloc[0] == 0.5 and m.iloc[1] == pytest.approx(0.1) and m.isna().iloc[2]
    d = df.assign(em=df["estimator"] + "/" + df["method"], m=m)
    panels = _panels(d, ("zenith_u_px", "cloud_base_altitude_m", "cloud_east_m"), value="m")
    assert panels == [("zenith_u_px", "calibration/auto"), ("cloud_base_altitude_m", "cloud_base/plane_sweep")]


def test_image_size_tables_split_by_representation(tmp_path):
    """A study of image size x cloud representation gets one size table per representation."""
    out = tmp_path / "res"
    cases = []
    values = [(s, r) for s in (128, 512) for r in ("surface", "volume")]
    for i, (size, rep) in enumerate(values):
        cid = f"s{size}-{rep}"
        d = out / "cases" / cid
        d.mkdir(parents=True)
        # the base error: 2 % (surface) or 4 % (volume) at 128 px, halved at 512 px
        err = (20.0 if rep == "surface" else 40.0) * (0.5 if size == 512 else 1.0)
        rec = {"case_id": cid, "index": i, "values": {"size": size, "representation": rep}, "status": "ok",
               "reason": None, "timing_s": {"render_s": 1.0, "estimate_s": 2.0, "score_s": 0.1},
               "peak_rss_mb": 400.0, "pid": 1, "drjit_threads": 1,
               "scores": [_score("cloud_base_altitude_m", 1000 + err, 1000)]}
        (d / "case.json").write_text(json.dumps(rec))
        (d / "done.json").write_text(json.dumps({"case_id": cid, "run": "r"}))
        cases.append(Case(i, cid, {"size": size, "representation": rep}, {}, {}))
    spec = StudySpec("r", "Resolution test.", {}, "inline", {}, {}, {},
                     {"size": [128, 512], "representation": ["surface", "volume"]})
    report = write_study_report(out, spec, cases).read_text()
    surface = report[report.index("## Error vs size, surface clouds"):report.index("## Error vs size, volume clouds")]
    volume = report[report.index("## Error vs size, volume clouds"):report.index("## Error vs representation")]
    assert "size=128 | size=512" in surface
    assert "| cloud_base_altitude_m | cloud_base/plane_sweep | auto | % | 2 | 1 | 2 |" in surface
    assert "| cloud_base_altitude_m | cloud_base/plane_sweep | auto | % | 4 | 2 | 2 |" in volume


def test_report_names_a_repository_scene_relative_to_the_repository(tmp_path):
    from pathlib import Path

    out, spec, cases = _cases(tmp_path, "baseline_m")
    root = Path(__file__).resolve().parents[2]
    spec = StudySpec("t", "A test study.", {}, str(root / "scenes" / "pair.toml"), {}, {}, {},
                     {"baseline_m": [100, 500]})
    report = write_study_report(out, spec, cases).read_text()
    assert "Base scene: `scenes/pair.toml`." in report and str(root) not in report
