"""Integrity figures of scored records: 95 % coverage, z, > 5 sigma counts, PL exceedance (HMI), availability.

:func:`integrity_table` summarises score records (``score.json`` rows, or a study's results
table) per estimator, method and quantity; :func:`write_integrity_report` writes it as
``integrity.md``/``integrity.csv`` in a study folder. :func:`reassess_study` re-runs the
estimators (with the current code) on every finished case's rendered images and re-scores them,
so the integrity layer can be evaluated on renders made earlier without rendering again.

Definitions (per group of scored records):

* ``claimed``: records whose 95 % interval is claimed (``interval_claimed``: status ok, a sigma,
  flag not ``unavailable``); ``coverage_pct``: share of them whose ci95 holds the truth;
  ``p_95``: the two-sided binomial p-value of that count were the true coverage 95 % (small
  groups: 64 of 64 has p = 0.08, so a group outside the 90-98 % band need not be miscalibrated),
  taken over ``units``, the distinct (case, station, cloud, frame) the records belong to: records
  of one unit (the probe zenith angles of one calibration, 7 per station) share their errors and
  are one sample, not several (the coverage counted over the units, a design-effect bound);
* ``median_abs_z``, ``p95_abs_z``, ``max_abs_z``: |error / sigma| over the claimed records; ``rms_z``:
  the root mean square of z (about 1 where the sigma is a true 1-sigma: below 1 the intervals are
  wider than the errors, above it narrower);
  ``beyond_5sigma``: how many of them have |z| > 5; ``ok_beyond_5sigma``: of those flagged ``ok``;
* ``ok``/``degraded``/``unavailable``: integrity flags of all scored records;
* protection levels (records with a ``protection_level``): ``hmi``: error beyond the PL while the
  flag is not ``unavailable``; ``hmi_rate`` over the available ones; ``availability_pct``: share
  not ``unavailable``; ``pl_median_m``: median PL of the available ones; ``*_no_al``: the same
  without the alert limit (every PL not flagged for a fault: what the PL itself claims);
  ``pl_exceeded_all``: errors beyond the PL among all PL records, flagged or not.
* ``merged_coverage_pct``/``separate_coverage_pct``: coverage on regions where true clouds touch
  (the scorer's ``merged``) and elsewhere.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

#: The band the 95 % intervals of every quantity and method that claims them must hold [%].
COVERAGE_BAND_PCT = (90.0, 98.0)


def _f(v):
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _true(v) -> bool:
    return v is True or isinstance(v, np.bool_) and bool(v) or (isinstance(v, str) and v.lower() == "true")


def integrity_table(rows, quantities=None) -> list:
    """One dict per (estimator, method, quantity) with the figures of the module docstring.

    ``quantities``: only these; None (the default): every scored quantity, so that no record that
    claims an interval is left out of the figures.
    """
    groups: dict = {}
    for s in rows:
        if (s.get("status") != "ok" or _f(s.get("error")) is None
                or (quantities is not None and s.get("quantity") not in quantities)):
            continue
        groups.setdefault((s.get("estimator"), s.get("method"), s.get("quantity")), []).append(s)
    out = []
    for (est, meth, q), rs in sorted(groups.items(), key=lambda kv: tuple(str(x) for x in kv[0])):
        claimed = [r for r in rs if _true(r.get("interval_claimed")) and r.get("covered") is not None
                   and not (isinstance(r.get("covered"), float) and math.isnan(r["covered"]))]
        cov = [bool(_true(r["covered"])) for r in claimed]
        units = len({_unit(r) for r in claimed})
        z = np.array([abs(_f(r.get("z_score"))) for r in claimed if _f(r.get("z_score")) is not None])
        zok = [abs(_f(r.get("z_score"))) for r in rs if r.get("integrity") == "ok" and _f(r.get("z_score")) is not None]
        merged = [bool(_true(r["covered"])) for r in claimed if _true(r.get("merged"))]
        sep = [bool(_true(r["covered"])) for r in claimed if not _true(r.get("merged"))]
        row = {"estimator": est, "method": meth, "quantity": q, "scored": len(rs), "claimed": len(claimed),
               "coverage_pct": 100 * float(np.mean(cov)) if cov else None,
               "units": units,
               "p_95": _p_95(round(units * float(np.mean(cov))), units) if cov else None,
               "median_abs_z": float(np.median(z)) if z.size else None,
               "p95_abs_z": float(np.percentile(z, 95)) if z.size else None,
               "rms_z": float(np.sqrt(np.mean(z ** 2))) if z.size else None,
               "max_abs_z": float(z.max()) if z.size else None,
               "beyond_5sigma": int((z > 5).sum()), "ok_beyond_5sigma": int(sum(1 for x in zok if x > 5)),
               "ok": sum(1 for r in rs if r.get("integrity") == "ok"),
               "degraded": sum(1 for r in rs if r.get("integrity") == "degraded"),
               "unavailable": sum(1 for r in rs if r.get("integrity") == "unavailable"),
               "merged_coverage_pct": 100 * float(np.mean(merged)) if merged else None,
               "separate_coverage_pct": 100 * float(np.mean(sep)) if sep else None}
        pls = [r for r in rs if _f(r.get("protection_level")) is not None or r.get("estimator") == "integrity"]
        if pls:
            avail = [r for r in pls if r.get("integrity") != "unavailable" and _f(r.get("protection_level")) is not None]
            hmi = [r for r in avail if _miss(r) > _f(r["protection_level"])]
            row.update(pl_records=len(pls), available=len(avail),
                       availability_pct=100 * len(avail) / len(pls), hmi=len(hmi),
                       hmi_rate=len(hmi) / len(avail) if avail else None,
                       pl_exceeded_all=sum(1 for r in pls if _f(r.get("protection_level")) is not None
                                           and _miss(r) > _f(r["protection_level"])),
                       pl_median_m=float(np.median([_f(r["protection_level"]) for r in avail])) if avail else None,
                       **_no_alert_limit(pls),
                       integrity_risk=_f(pls[0].get("integrity_risk")))
        out.append(row)
    return out


def _unit(r) -> tuple:
    """What a record's error is shared with: its case, station, cloud and frame (a record that names
    no station is a unit of its own)."""
    if r.get("station") is None:
        return ("record", id(r))
    return tuple(str(r.get(k)) for k in ("case_id", "station", "cloud", "frame"))


def _p_95(k: int, n: int):
    """Two-sided binomial p-value of ``k`` of ``n`` intervals holding the truth at a true coverage of 95 %."""
    if n == 0:
        return None
    from scipy.stats import binomtest  # noqa: PLC0415

    return float(binomtest(int(k), int(n), 0.95).pvalue)


def _miss(r) -> float:
    """The error a protection level bounds: the horizontal miss distance, or |error|."""
    h = _f(r.get("horizontal_error_m"))
    return h if h is not None else abs(_f(r["error"]))


def _no_alert_limit(pls: list) -> dict:
    """The PL figures without the alert limit: every PL not flagged for a fault (the PL's own claim)."""
    av = [r for r in pls if r.get("integrity_without_alert_limit") not in (None, "unavailable")
          and _f(r.get("protection_level")) is not None]
    hmi = [r for r in av if _miss(r) > _f(r["protection_level"])]
    return {"available_no_al": len(av), "availability_no_al_pct": 100 * len(av) / len(pls) if pls else None,
            "hmi_no_al": len(hmi), "pl_median_no_al_m": float(np.median([_f(r["protection_level"]) for r in av]))
            if av else None}


def format_table(table: list) -> str:
    """A markdown table of :func:`integrity_table`."""
    if not table:
        return "(no scored geometry records)"
    cols = ["estimator", "method", "quantity", "scored", "claimed", "units", "coverage_pct", "p_95", "rms_z",
            "median_abs_z", "p95_abs_z",
            "beyond_5sigma", "ok_beyond_5sigma", "ok", "degraded", "unavailable", "merged_coverage_pct",
            "separate_coverage_pct", "available", "availability_pct", "hmi", "pl_median_m", "available_no_al",
            "availability_no_al_pct", "hmi_no_al", "pl_median_no_al_m", "pl_exceeded_all"]

    def fmt(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)

    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in table:
        lines.append("| " + " | ".join(fmt(r.get(c)) for c in cols) + " |")
    return "\n".join(lines)


def outside_band(table: list, band=COVERAGE_BAND_PCT) -> list:
    """Lines naming each group whose claimed intervals' coverage lies outside ``band`` [%]."""
    out = []
    for r in table:
        c = r.get("coverage_pct")
        if c is None or band[0] <= c <= band[1]:
            continue
        side = "below" if c < band[0] else "above"
        per = "" if r.get("units") in (None, r["claimed"]) else f" in {r['units']} units"
        out.append(f"- {r['estimator']} / {r['method']} / {r['quantity']}: {c:.1f} % of {r['claimed']}{per} "
                   f"({side} {band[0]:g}-{band[1]:g} %; rms z {r['rms_z']:.2f}; p = {r['p_95']:.2g} at a true 95 %)")
    return out


def case_dirs(out_dir) -> list:
    """Finished case folders of a study (``cases/<id>/`` with ``done.json`` and ``render/``)."""
    d = Path(out_dir) / "cases"
    return sorted(p for p in d.iterdir() if (p / "done.json").is_file() and (p / "render").is_dir()) if d.is_dir() else []


def reassess_study(out_dir, *, progress=None) -> list:
    """Re-estimate and re-score every finished case's render with the current code; returns all score rows.

    Writes ``render/estimates.json`` and ``render/score.json`` of each case (the case record and
    its fingerprint are left as they were: the renders are the study's, the estimates this code's).
    """
    from allsky_core.errors import AllskyError  # noqa: PLC0415
    from allsky_core.pipeline import EstimateOptions, estimate_scene  # noqa: PLC0415
    from allsky_core.pipeline.io import atomic_write_json  # noqa: PLC0415
    from allsky_core.pipeline.observation import load_observation  # noqa: PLC0415
    from synth.harness.score import score_dir  # noqa: PLC0415

    rows = []
    dirs = case_dirs(out_dir)
    for i, c in enumerate(dirs):
        case = json.loads((c / "case.json").read_text())
        try:
            doc = estimate_scene(load_observation(c / "render"), EstimateOptions.from_dict(case["estimate_options"]))
            atomic_write_json(c / "render" / "estimates.json", doc)
            scores = score_dir(c / "render")
        except AllskyError as exc:
            scores = [{"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}]
        for s in scores:
            s["case_id"] = case["case_id"]
            s.update({f"factor_{k}": v for k, v in (case.get("values") or {}).items()})
        rows += scores
        if progress is not None:
            progress(i + 1, len(dirs))
    return rows


def write_integrity_report(out_dir, rows, title: str, note: str = "") -> Path:
    """``integrity.md`` and ``integrity.json`` (the table) in ``out_dir``."""
    from allsky_core.pipeline.io import atomic_write_json, atomic_write_text  # noqa: PLC0415

    table = integrity_table(rows)
    out = Path(out_dir)
    atomic_write_json(out / "integrity.json", table)
    n_cases = len({r.get("case_id") for r in rows if r.get("case_id")})
    clouds = {(r.get("case_id"), r.get("station"), r.get("true_cloud")) for r in rows
              if r.get("estimator") == "integrity" and r.get("true_cloud") is not None}
    text = [f"# {title}", "", note, "",
            f"{n_cases} cases, {len(clouds)} (case, station, true cloud) protection-level pairs.", "",
            format_table(table), "",
            f"Groups outside the {COVERAGE_BAND_PCT[0]:g}-{COVERAGE_BAND_PCT[1]:g} % band "
            "(small groups say little: 8 of 8 is 100 %):", "",
            *(outside_band(table) or ["- none"]), ""]
    return atomic_write_text(out / "integrity.md", "\n".join(text))


def main(argv=None) -> int:
    """``python -m synth.harness.integrity STUDY_DIR [--reassess] [--title T]``: integrity.md of a study folder."""
    import argparse  # noqa: PLC0415

    ap = argparse.ArgumentParser(prog="python -m synth.harness.integrity", description=main.__doc__)
    ap.add_argument("study_dir")
    ap.add_argument("--reassess", action="store_true", help="re-estimate every case's render with this code first")
    ap.add_argument("--title", default="Integrity")
    ap.add_argument("--note", default="")
    a = ap.parse_args(argv)
    if a.reassess:
        rows = reassess_study(a.study_dir, progress=lambda i, n: print(f"reassessed {i}/{n}", flush=True))
    else:
        rows = []
        for c in case_dirs(a.study_dir):
            case = json.loads((c / "case.json").read_text())
            for s in json.loads((c / "render" / "score.json").read_text()):
                s["case_id"] = case["case_id"]
                rows.append(s)
    print(write_integrity_report(a.study_dir, rows, a.title, a.note))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
