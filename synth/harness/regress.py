"""Regression on committed rendered pairs: ``allsky regress``.

``renders/reference/<case>/`` holds small render directories (each fisheye
projection at two cloud-base altitudes, 256 px: PNG frames, observation.json,
truth.json and the truth ``cloud_id`` masks; the radiance EXR and the per-pixel
hit positions are left out to keep the files small). ``bounds.toml`` holds, per
case and per estimator/method/quantity, a bound on one score statistic, derived
from the measured scores:

    bound = min(goal, MARGIN x measured + FLOOR)

where *goal* is the target of the issue that owns the estimator (none for the
thesis's methods and for widths). A statistic whose measured value already
misses its goal still gets a regression bound, ``MARGIN x measured + FLOOR``
(wider than the goal, so the bound carries ``over_goal = true``), so that it
getting worse fails the regression too; it is also listed under
``[[over_goal]]`` and printed on every run. Every
estimator that produced values when the bounds were measured must still produce
at least one (``min_ok``). The estimators run in memory; nothing is written
into the reference folders.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import tomllib
from pathlib import Path

import numpy as np

from allsky_core.errors import InputError
from synth.paths import REFERENCE_DIR

#: Multiplier on the measured statistic, and the absolute floor per statistic unit.
MARGIN = 1.5
FLOOR = {"median_abs_rel_error": 0.002, "max_abs_rel_error": 0.0002, "max_abs_error_px": 0.02,
         "max_abs_error_deg": 0.01, "max_abs_error": 0.005}

#: Reference cases: (projection, cloud base above the site [m]).
REFERENCE_CASES = [(p, z) for p in ("equidistant", "equisolid", "orthographic", "stereographic")
                   for z in (1000, 2500)]

#: Lower-edge rounding of the reference pairs' clouds: they were rendered with the generator's
#: undercut edge (1, the default until the default became ``synth.clouds.DEFAULT_BASE_ROUNDING``),
#: and a rebuild keeps it so that it renders the committed pairs' clouds [-].
REFERENCE_BASE_ROUNDING = 1.0


def statistic_for(quantity: str) -> str:
    """The score statistic bounded for a quantity."""
    if quantity in ("zenith_u_px", "zenith_v_px"):
        return "max_abs_error_px"
    if quantity in ("heading_deg", "tilt_deg", "pixel_zenith_deg"):
        return "max_abs_error_deg"
    if quantity == "horizon_radius_px":
        return "max_abs_rel_error"
    if quantity == "cloud_fraction":
        return "max_abs_error"
    return "median_abs_rel_error"


def goal_for(estimator: str, method: str, quantity: str):
    """The issue's goal for a statistic, or None (thesis methods, widths, protection levels).

    Sources: calibration (zenith pixel <= 0.2 px, horizon radius <= 0.2 %, heading and
    tilt <= 0.1 deg), geometry (two-camera base median <= 2 %, one-camera <= 5 %, top
    within 15 %, position within 2 % of range, which also bounds the distance per height of the
    calibrated zenith-angle map), cloudiness (cloud fraction <= 3 points).
    """
    if "thesis" in method or estimator == "integrity":
        # a protection level bounds an error at a stated risk; it has no accuracy goal of its own
        return None
    if quantity in ("zenith_u_px", "zenith_v_px"):
        return 0.2
    if quantity == "horizon_radius_px":
        return 0.002
    if quantity in ("heading_deg", "tilt_deg"):
        return 0.1
    if quantity == "cloud_fraction":
        return 0.03
    if quantity == "cloud_base_altitude_m":
        return 0.05 if method == "one_camera_tracking" else 0.02
    if quantity == "cloud_top_altitude_m":
        return 0.15
    if quantity in ("cloud_east_m", "cloud_north_m", "cloud_distance_m", "distance_per_height"):
        return 0.02
    return None


_SKIP = ("cloud_latitude_deg", "cloud_longitude_deg")


def measure_case(case_dir) -> list:
    """Estimate and score one reference render directory in memory; returns score records."""
    from allsky_core.pipeline import EstimateOptions, estimate_scene  # noqa: PLC0415
    from allsky_core.pipeline.observation import load_observation  # noqa: PLC0415
    from synth.harness.score import read_station_positions, score_estimates  # noqa: PLC0415
    from synth.harness.truth import load_truth  # noqa: PLC0415

    doc = estimate_scene(load_observation(case_dir), EstimateOptions())
    return score_estimates(doc, load_truth(case_dir), read_station_positions(case_dir))


def statistics(scores: list) -> dict:
    """``{(estimator, method, quantity): {"statistic", "value", "n_ok"}}`` of one case."""
    groups: dict = {}
    for s in scores:
        if s.get("quantity") in _SKIP:
            continue
        key = (s["estimator"], s["method"], s.get("quantity") or "-")
        groups.setdefault(key, []).append(s)
    out = {}
    for key, rows in groups.items():
        ok = [r for r in rows if r["status"] == "ok" and r["error"] is not None]
        stat = statistic_for(key[2])
        value = None
        if ok:
            if stat == "median_abs_rel_error":
                rel = [abs(r["rel_error"]) for r in ok if r["rel_error"] is not None]
                value = float(np.median(rel)) if rel else None
            elif stat == "max_abs_rel_error":
                rel = [abs(r["rel_error"]) for r in ok if r["rel_error"] is not None]
                value = float(max(rel)) if rel else None
            else:
                value = float(max(abs(r["error"]) for r in ok))
        out[key] = {"statistic": stat, "value": value, "n_ok": len(ok), "n": len(rows)}
    return out


def reference_cases(ref_dir) -> list:
    ref = Path(ref_dir)
    if not ref.is_dir():
        raise InputError(f"{ref}: reference directory not found")
    cases = sorted(p for p in ref.iterdir() if p.is_dir() and any(p.glob("*/observation.json")))
    if not cases:
        raise InputError(f"{ref}: no reference render directories (<case>/<station>/observation.json)")
    return cases


def _measure_all(cases, workers: int):
    if workers <= 1 or len(cases) == 1:
        return [measure_case(c) for c in cases]
    import concurrent.futures as cf  # noqa: PLC0415
    import multiprocessing as mp  # noqa: PLC0415

    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        return list(ex.map(measure_case, cases))


def derive_bounds(measured: dict) -> dict:
    """The ``bounds.toml`` document from ``{case: statistics(...)}``."""
    bounds, over, failing = [], [], []
    for case, stats in sorted(measured.items()):
        for (est, method, q), st in sorted(stats.items()):
            entry = {"case": case, "estimator": est, "method": method, "quantity": q}
            if st["n_ok"] == 0:
                failing.append({**entry, "records": st["n"]})
                continue
            goal = goal_for(est, method, q)
            b = {**entry, "statistic": st["statistic"], "min_ok": 1, "measured_ok": st["n_ok"]}
            if st["value"] is not None:
                b["measured"] = round(st["value"], 6)
                raw = MARGIN * st["value"] + FLOOR[st["statistic"]]
                if goal is not None and st["value"] > goal:
                    # Misses its goal: a regression bound all the same, flagged.
                    over.append({**entry, "statistic": st["statistic"], "measured": b["measured"], "goal": goal})
                    b["max"] = round(raw, 6)
                    b["goal"] = goal
                    b["over_goal"] = True
                else:
                    b["max"] = round(min(raw, goal) if goal is not None else raw, 6)
                    if goal is not None:
                        b["goal"] = goal
            bounds.append(b)
    return {"margin": MARGIN, "floor": FLOOR, "bound": bounds, "over_goal": over, "failing": failing}


@dataclasses.dataclass(frozen=True)
class RegressResult:
    passed: bool
    rows: tuple
    over_goal: tuple
    failing: tuple


def load_bounds(ref_dir) -> dict:
    path = Path(ref_dir) / "bounds.toml"
    if not path.is_file():
        raise InputError(f"{path}: missing; measure it with `allsky regress --update-bounds`")
    from allsky_core.validation import read_bounds_document  # noqa: PLC0415

    return read_bounds_document(path)


def regress(ref_dir=REFERENCE_DIR, *, update: bool = False, workers: int = 2) -> RegressResult:
    """Re-run the estimators on every reference case and check the bounds (or rewrite them)."""
    ref = Path(ref_dir)
    cases = reference_cases(ref)
    if not update:
        load_bounds(ref)  # a missing or malformed bounds file fails before the estimators run
    scores = _measure_all(cases, min(workers, len(cases)))
    measured = {c.name: statistics(s) for c, s in zip(cases, scores)}
    if update:
        import tomli_w  # noqa: PLC0415

        from allsky_core.pipeline.io import atomic_write_text  # noqa: PLC0415

        doc = derive_bounds(measured)
        header = ("# Score bounds of the reference renders, measured by `allsky regress --update-bounds`.\n"
                  f"# bound max = min(goal, {MARGIN} x measured + floor); a statistic that misses its goal gets\n"
                  f"# max = {MARGIN} x measured + floor with over_goal = true, and is listed under over_goal.\n")
        atomic_write_text(ref / "bounds.toml", header + tomli_w.dumps(doc))
    bounds = load_bounds(ref)
    rows = []
    ok_all = True
    for b in bounds.get("bound", []):
        st = measured.get(b["case"], {}).get((b["estimator"], b["method"], b["quantity"]))
        n_ok = st["n_ok"] if st else 0
        value = st["value"] if st else None
        problems = []
        if b["case"] not in measured:
            problems.append("reference case missing")
        if n_ok < b.get("min_ok", 1):
            problems.append(f"{n_ok} values, expected at least {b.get('min_ok', 1)}")
        if "max" in b and (value is None or not math.isfinite(value) or value > b["max"]):
            problems.append(f"{b['statistic']} {value} above bound {b['max']}")
        ok_all &= not problems
        rows.append({**b, "value": value, "n_ok": n_ok, "ok": not problems, "problems": problems})
    return RegressResult(ok_all, tuple(rows), tuple(bounds.get("over_goal", [])), tuple(bounds.get("failing", [])))


def format_result(res: RegressResult) -> str:
    lines = []
    for r in res.rows:
        v = "-" if r["value"] is None else f"{r['value']:.4g}"
        bound = f"<= {r['max']:.4g}" if "max" in r else "(no error bound)"
        if r.get("over_goal"):
            bound += f" [over goal {r['goal']:g}]"
        lines.append(f"{'PASS' if r['ok'] else 'FAIL'}  {r['case']:<24} {r['estimator']}/{r['method']}/{r['quantity']:<22} "
                     f"{r['statistic']} {v} {bound}  n={r['n_ok']}" + (f"  [{'; '.join(r['problems'])}]"
                                                                       if r["problems"] else ""))
    for o in res.over_goal:
        lines.append(f"OVER GOAL  {o['case']:<24} {o['estimator']}/{o['method']}/{o['quantity']}: "
                     f"{o['statistic']} measured {o['measured']:.4g} > goal {o['goal']:g}")
    for f in res.failing:
        lines.append(f"NOT RUNNING  {f['case']:<24} {f['estimator']}/{f['method']}/{f['quantity']} "
                     "(failed when the bounds were measured)")
    n_fail = sum(1 for r in res.rows if not r["ok"])
    lines.append(f"{len(res.rows) - n_fail} of {len(res.rows)} bounds hold; {len(res.over_goal)} statistics miss "
                 f"their goal; {len(res.failing)} estimators did not run -> {'PASS' if res.passed else 'FAIL'}")
    return "\n".join(lines)


def build_references(ref_dir=REFERENCE_DIR, size: int = 256, spp: int = 16) -> list:
    """Render the reference cases (study pair scene, 180 deg lenses) and keep the small files only."""
    from synth.harness.factors import apply_scene_factors, set_dotted  # noqa: PLC0415
    from synth.harness.study import load_study  # noqa: PLC0415
    from synth.render import render_scene  # noqa: PLC0415
    from synth.scene import load_scene  # noqa: PLC0415

    ref = Path(ref_dir)
    spec = load_study("lens-comparison")
    out = []
    for proj, z in REFERENCE_CASES:
        scene = apply_scene_factors(spec.scene, {"projection": proj, "cloud_base_m": z, "seed": 1,
                                                 "base_rounding": REFERENCE_BASE_ROUNDING})
        for k, v in spec.fixed.items():
            set_dotted(scene, k, v)
        scene["render"].update({"size": size, "spp": spp})
        scene["name"] = f"ref-{proj}-{z}"
        d = ref / f"{proj}-{z}"
        render_scene(load_scene(scene), d, progress=False, force=True)  # rebuilt on purpose
        strip_reference(d)
        out.append(d)
    return out


def strip_reference(d: Path) -> None:
    """Drop the radiance EXR and the per-pixel hit positions (the scorer needs only ``cloud_id``)."""
    for p in d.glob("*/*.exr"):
        p.unlink()
    for p in d.glob("*/truth/*.npz"):
        with np.load(p) as z:
            ids = z["cloud_id"]
        tmp = p.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, cloud_id=ids)
        shutil.move(tmp, p)


if __name__ == "__main__":
    import sys

    if sys.argv[1:2] == ["build"]:
        for d in build_references():
            print(d)
