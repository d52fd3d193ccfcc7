"""The report of one scored scene (``allsky demo``): images, cloud overlays, geo-referenced map, scores."""

from __future__ import annotations

from pathlib import Path


from allsky_core.pipeline.io import atomic_write_text
from synth.harness.report import _md_table


def _georef_figure(scene_dir: Path, estimates: dict, artifacts: dict, scores: list, out: Path):
    """Station A's image on the estimated cloud-base plane, estimated (x) and true (o) cloud centres."""
    from allsky_core.pipeline.report import georef_map  # noqa: PLC0415

    obs = artifacts["observation"]
    te = {}
    for s in scores:
        if s["status"] == "ok" and s["quantity"] in ("cloud_east_m", "cloud_north_m") and s["station"] == obs.reference.name:
            te.setdefault(s["true_cloud"], {})[s["quantity"]] = s["truth"]
    truth = {c: (v["cloud_east_m"], v["cloud_north_m"]) for c, v in te.items() if len(v) == 2}
    return georef_map(scene_dir, estimates, obs, artifacts["calibrations"], out, truth_points=truth)


def write_scene_report(scene_dir, scores: list, estimates: dict, artifacts: dict) -> Path:
    """``DIR/report.md`` with the images, cloud overlays, the geo-referenced map and the score table."""
    scene_dir = Path(scene_dir)
    fig_dir = scene_dir / "report"
    obs = artifacts["observation"]
    lines = [f"# Scene `{estimates['scene']}`", "",
             f"Stations: " + ", ".join(f"{s.name} ({s.latitude_deg:.5f}, {s.longitude_deg:.5f}, "
                                        f"{s.altitude_m:.1f} m, {s.lens_spec['projection']} "
                                        f"{s.lens_spec['fov_deg']:g} deg)" for s in obs.stations) + ".", "",
             "## Images and cloud masks", "", "| station | image | cloud overlay |", "|---|---|---|"]
    for st in obs.stations:
        img = f"{st.name}/{st.frames[0].image_name}"
        res = artifacts["cloudiness"].get((st.name, 0))
        ov = "-"
        if res is not None:
            p = res.write_overlay(fig_dir / f"overlay_{st.name}.png", st.frames[0].image)
            ov = f"![overlay {st.name}]({Path(p).relative_to(scene_dir).as_posix()})"
        lines.append(f"| {st.name} | ![{st.name}]({img}) | {ov} |")
    lines.append("")
    try:
        path, why = _georef_figure(scene_dir, estimates, artifacts, scores, fig_dir / "georef_map.png")
    except Exception as exc:  # noqa: BLE001 (the report says why the map is missing)
        path, why = None, f"{type(exc).__name__}: {exc}"
    lines += ["## Geo-referenced map", ""]
    lines += [f"![map]({path.relative_to(scene_dir).as_posix()})" if path else f"_{why}_", ""]
    import pandas as pd  # noqa: PLC0415

    df = pd.DataFrame(scores)
    ok = df[df["status"] == "ok"] if not df.empty else df
    lines += ["## Scores", "", "`error = estimate - truth`; relative errors against the height above the "
              "station (altitudes), the range (positions) or the true value.", ""]
    if not ok.empty:
        cols = ["estimator", "method", "quantity", "definition", "station", "cloud", "true_cloud", "estimate",
                "truth", "error", "rel_error", "uncertainty", "covered"]
        lines.append(_md_table(ok[[c for c in cols if c in ok]].astype(object).where(ok.notna(), "-")))
    bad = df[df["status"] != "ok"] if not df.empty else df
    if not bad.empty:
        lines += ["", "## Not scored", "", _md_table(bad[["estimator", "method", "station", "status", "reason"]]
                                                    .astype(object).where(bad.notna(), "-"))]
    return atomic_write_text(scene_dir / "report.md", "\n".join(lines) + "\n")
