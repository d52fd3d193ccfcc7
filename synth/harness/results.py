"""The results table of a study, rebuilt from the finished case records every time."""

from __future__ import annotations

import json
from pathlib import Path

from allsky_core.pipeline.io import atomic_write_bytes, atomic_write_text

#: Score-record columns kept in the results table.
SCORE_COLUMNS = ("estimator", "method", "quantity", "station", "cloud", "frame", "status", "estimate", "truth",
                 "error", "abs_error", "rel_error", "uncertainty", "covered", "z_score", "true_cloud",
                 "association", "merged", "zenith_deg", "definition", "reason", "integrity", "interval_claimed",
                 "protection_level", "integrity_without_alert_limit", "horizontal_error_m", "pl_exceeded", "hmi")


def load_case_records(out_dir, cases=None) -> list:
    """Case records (``cases/<id>/case.json``) of the finished cases, in case order."""
    cases_dir = Path(out_dir) / "cases"
    if cases is None:
        ids = sorted(p.name for p in cases_dir.iterdir() if (p / "done.json").is_file()) if cases_dir.is_dir() else []
    else:
        ids = [c.case_id for c in cases if (cases_dir / c.case_id / "done.json").is_file()]
    return [json.loads((cases_dir / i / "case.json").read_text()) for i in ids]


def results_frame(records: list):
    """One row per score record per case, with the case's factor values as columns (pandas).

    ``preset`` is the case's estimate preset (``auto``, ``thesis``, ``level``); the score
    records' ``method`` column (the estimator's method) wins over a ``method`` factor.
    """
    import pandas as pd  # noqa: PLC0415

    rows = []
    for rec in records:
        # ``preset``: the case's estimate preset (EstimateOptions.method); a ``method`` factor's value
        # would otherwise be hidden under the score records' own ``method`` column.
        base = {"case_id": rec["case_id"], "case_index": rec.get("index"), "case_status": rec["status"],
                **{f"{k}": v for k, v in rec["values"].items()},
                "preset": (rec.get("estimate_options") or {}).get("method", rec["values"].get("method", "auto"))}
        if not rec.get("scores"):
            rows.append({**base, "status": rec["status"], "reason": rec.get("reason")})
            continue
        for s in rec["scores"]:
            rows.append({**base, **{c: s.get(c) for c in SCORE_COLUMNS}})
    df = pd.DataFrame(rows)
    for c in ("estimate", "truth", "error", "abs_error", "rel_error", "uncertainty", "z_score", "zenith_deg"):
        if c in df:
            df[c] = pd.to_numeric(df[c], errors="coerce")
    return df


def cases_frame(records: list):
    """One row per case: factor values, status, timing and peak memory."""
    import pandas as pd  # noqa: PLC0415

    rows = []
    for rec in records:
        t = rec.get("timing_s") or {}
        rows.append({"case_id": rec["case_id"], "case_index": rec.get("index"), **rec["values"],
                     "status": rec["status"], "reason": rec.get("reason"), "render_s": t.get("render_s"),
                     "estimate_s": t.get("estimate_s"), "score_s": t.get("score_s"),
                     "peak_rss_mb": rec.get("peak_rss_mb"), "pid": rec.get("pid"),
                     "drjit_threads": rec.get("drjit_threads"), "n_scores": len(rec.get("scores") or [])})
    return pd.DataFrame(rows)


def rebuild_results(out_dir, cases=None) -> Path:
    """Write ``results.csv`` (and ``results.parquet`` with pyarrow) and ``cases.csv``; returns the CSV path."""
    out = Path(out_dir)
    recs = load_case_records(out, cases)
    df = results_frame(recs)
    csv = out / "results.csv"
    atomic_write_text(csv, df.to_csv(index=False))
    atomic_write_text(out / "cases.csv", cases_frame(recs).to_csv(index=False))
    try:
        import io  # noqa: PLC0415

        import pyarrow  # noqa: F401, PLC0415

        buf = io.BytesIO()
        df.astype({c: "string" for c in df.columns if df[c].dtype == object}).to_parquet(buf, index=False)
        atomic_write_bytes(out / "results.parquet", buf.getvalue())
    except ImportError:
        pass
    return csv
