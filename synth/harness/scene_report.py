"""The report of one scored scene (``allsky demo``): images, cloud overlays, geo-referenced map, scores."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from allsky_core.pipeline.io import atomic_write_bytes, atomic_write_text
from synth.harness.report import _md_table


def _plt():
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt


def _savefig(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def _georef_figure(scene_dir: Path, estimates: dict, artifacts: dict, scores: list, out: Path):
    """Station A's image on the estimated cloud-base plane, estimated (x) and true (o) cloud centres."""
    from allsky_core.geometry.georef import georeference  # noqa: PLC0415

    obs = artifacts["observation"]
    ref = obs.reference
    base = None
    for r in estimates["records"]:
        if r["status"] == "ok" and r["quantity"] == "cloud_base_altitude_m" and r.get("cloud") == "scene":
            base = r
            break
    if base is None or ref.name not in artifacts["calibrations"]:
        return None, "no cloud-base estimate or no calibration: no geo-referenced map"
    pos = {"latitude_deg": ref.latitude_deg, "longitude_deg": ref.longitude_deg, "altitude_m": ref.altitude_m}
    cam = artifacts["calibrations"][ref.name]
    gm = georeference(ref.frames[0].image, cam, base["estimate"], pos, max_zenith_deg=70.0, reference=pos)
    h, w = gm.shape
    e0, n0 = gm.enu(0, 0)[:2]
    e1, n1 = gm.enu(w - 1, h - 1)[:2]
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    ax.imshow(gm.image, extent=(min(e0, e1), max(e0, e1), min(n0, n1), max(n0, n1)), origin="upper"
              if n0 > n1 else "lower")
    for name, enu in ((s, estimates["stations"][s]["enu_m"]) for s in estimates["stations"]):
        ax.plot(enu[0], enu[1], "k^", ms=8)
        ax.annotate(name, (enu[0], enu[1]), xytext=(4, 4), textcoords="offset points")
    est = {}
    for r in estimates["records"]:
        if r["status"] == "ok" and r["quantity"] in ("cloud_east_m", "cloud_north_m") and r["station"] == ref.name:
            est.setdefault(r["cloud"], {})[r["quantity"]] = r["estimate"]
    for c, v in est.items():
        if len(v) == 2:
            ax.plot(v["cloud_east_m"], v["cloud_north_m"], "rx", ms=9, mew=2)
            ax.annotate(c, (v["cloud_east_m"], v["cloud_north_m"]), color="r", xytext=(4, -10),
                        textcoords="offset points", fontsize=7)
    tr = [s for s in scores if s["status"] == "ok" and s["quantity"] in ("cloud_east_m", "cloud_north_m")
          and s["station"] == ref.name]
    te = {}
    for s in tr:
        te.setdefault(s["true_cloud"], {})[s["quantity"]] = s["truth"]
    for c, v in te.items():
        if len(v) == 2:
            ax.plot(v["cloud_east_m"], v["cloud_north_m"], "o", mfc="none", mec="lime", ms=10, mew=2)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(f"station {ref.name} on the plane at {base['estimate']:.0f} m "
                 f"({base['method']}); x estimate, o truth", fontsize=8)
    return _savefig(fig, out), None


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
