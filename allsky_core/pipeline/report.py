"""The field report of an estimated observation directory (``allsky report DIR``): no truth needed.

What a field team looks at after ``allsky estimate``: each station's image with its cloud mask,
the geo-referenced cloud map (the reference station's image on the estimated cloud-base plane,
the located clouds with their 95 % position intervals), and the numbers: each station's camera
(heading, tilt, zenith pixel, image-circle radius) with sigma and source, the cloud fraction per
segmentation, and per cloud its base by every method, its top, position and width, each with
its sigma and what the sigma contains.

Inputs are ``DIR/estimates.json`` and the products ``allsky estimate`` writes next to it
(:func:`write_products`: ``DIR/products/<station>/camera.json`` and
``cloud_mask_NNN.png``). Figures are PNG, written atomically; matplotlib is imported only here.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np

from allsky_core.errors import InputError
from allsky_core.pipeline.io import atomic_write_bytes, atomic_write_png, atomic_write_text

#: Longest side of the overlay pictures in the report [px] (full-size overlays would be tens of MB).
OVERLAY_MAX_SIDE_PX = 1200

#: Value of the cloud-mask PNGs: not classified (outside the sky), clear sky, cloud [DN].
MASK_OUTSIDE, MASK_CLEAR, MASK_CLOUD = 0, 128, 255


def products_dir(scene_dir, station: str) -> Path:
    """``DIR/products/<station>``: where ``allsky estimate`` keeps a station's camera and masks."""
    return Path(scene_dir) / "products" / station


def write_products(scene_dir, artifacts: dict) -> list:
    """Write each station's camera and each frame's cloud mask; returns the paths written.

    Parameters
    ----------
    scene_dir : path-like
        Observation directory.
    artifacts : dict
        Filled by :func:`~allsky_core.pipeline.estimate.estimate_scene`: ``calibrations``
        (station -> Calibration or Camera) and ``cloudiness`` ((station, frame) -> CloudinessResult).
    """
    written = []
    for name, cal in artifacts.get("calibrations", {}).items():
        d = products_dir(scene_dir, name)
        d.mkdir(parents=True, exist_ok=True)
        if hasattr(cal, "to_json"):
            written.append(Path(cal.to_json(d / "camera.json")))
        else:
            written.append(atomic_write_text(d / "camera.json", json.dumps({"camera": cal.to_dict()}, indent=1)))
    for (name, frame), res in artifacts.get("cloudiness", {}).items():
        seg = res.segmentation
        mask = np.full(seg.cloud.shape, MASK_OUTSIDE, np.uint8)
        mask[seg.valid] = MASK_CLEAR
        mask[seg.cloud] = MASK_CLOUD
        d = products_dir(scene_dir, name)
        d.mkdir(parents=True, exist_ok=True)
        written.append(atomic_write_png(d / f"cloud_mask_{frame:03d}.png", np.repeat(mask[..., None], 3, axis=2)))
    return written


def read_camera(scene_dir, station: str):
    """The camera ``allsky estimate`` used for a station (a Calibration or a Camera), or None."""
    path = products_dir(scene_dir, station) / "camera.json"
    if not path.is_file():
        return None
    from allsky_core.calibration import Calibration  # noqa: PLC0415
    from allsky_core.camera import Camera  # noqa: PLC0415

    doc = json.loads(path.read_text())
    if "parameter_names" in doc:
        return Calibration.from_json(path)
    return Camera.from_dict(doc["camera"])


def _plt():
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt


def save_figure(fig, path) -> Path:
    """Write a matplotlib figure as PNG atomically and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def _small(image, max_side: int = OVERLAY_MAX_SIDE_PX):
    import cv2  # noqa: PLC0415

    h, w = image.shape[:2]
    s = min(1.0, max_side / max(h, w))
    if s >= 1.0:
        return image
    return cv2.resize(image, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)


def overlay_figure(image, mask, out) -> Path:
    """The image with its cloud mask: cloud tinted red, outside the classified sky darkened."""
    img = _small(np.asarray(image)).astype(np.float32)
    m = _small(np.asarray(mask))
    if m.ndim == 3:
        m = m[..., 0]
    if m.shape[:2] != img.shape[:2]:  # a frame fused binned at ingest, its mask at full size
        import cv2  # noqa: PLC0415

        m = cv2.resize(np.ascontiguousarray(m), (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST)
    cloud, clear = m >= (MASK_CLOUD + MASK_CLEAR) // 2, (m > MASK_OUTSIDE // 2 + 32) & (m < 192)
    outside = ~(cloud | clear)
    img[cloud] = 0.55 * img[cloud] + 0.45 * np.array([255, 40, 40], np.float32)
    img[outside] *= 0.35
    return atomic_write_png(out, np.clip(img + 0.5, 0, 255).astype(np.uint8))


def cloud_table(records: list) -> dict:
    """Cloud label -> {quantity/method: record} of the ok geometry records (base, top, position, width)."""
    out = {}
    for r in records:
        if r.get("status") != "ok" or r.get("cloud") in (None, "scene"):
            continue
        if r["estimator"] not in ("cloud_base", "cloud_top", "cloud_location", "cloud_width"):
            continue
        out.setdefault(str(r["cloud"]), {})[f"{r['quantity']} ({r['method']})"] = r
    return out


def georef_map(scene_dir, estimates: dict, observation, cameras: dict, out, truth_points: dict | None = None):
    """The reference station's image on the estimated cloud-base plane, with the located clouds.

    Estimated cloud centres are crosses with their 95 % intervals in east and north;
    ``truth_points`` (cloud -> (east, north) [m]), when given by the harness, are circles.
    Returns ``(path, None)`` or ``(None, reason)``.
    """
    from allsky_core.geometry.georef import georeference  # noqa: PLC0415

    ref = observation.reference
    base = next((r for r in estimates["records"] if r["status"] == "ok" and r["quantity"] == "cloud_base_altitude_m"
                 and r.get("cloud") == "scene"), None)
    if base is None or cameras.get(ref.name) is None:
        return None, "no scene cloud-base estimate or no camera for the reference station: no geo-referenced map"
    pos = {"latitude_deg": ref.latitude_deg, "longitude_deg": ref.longitude_deg, "altitude_m": ref.altitude_m}
    cam, img = cameras[ref.name], ref.frames[0].image
    if ref.binned > 1:  # a frame fused binned at ingest: the full-size camera on the binned pixels
        from allsky_core.pipeline.working import scale_calibration  # noqa: PLC0415

        cam = scale_calibration(cam, ref.binned, img.shape[1], img.shape[0])
    gm = georeference(img, cam, base["estimate"], pos, max_zenith_deg=70.0, reference=pos)
    h, w = gm.shape
    e0, n0 = gm.enu(0, 0)[:2]
    e1, n1 = gm.enu(w - 1, h - 1)[:2]
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    ax.imshow(gm.image, extent=(min(e0, e1), max(e0, e1), min(n0, n1), max(n0, n1)),
              origin="upper" if n0 > n1 else "lower")
    for name, st in estimates["stations"].items():
        enu = st["enu_m"]
        ax.plot(enu[0], enu[1], "k^", ms=8)
        ax.annotate(name, (enu[0], enu[1]), xytext=(4, 4), textcoords="offset points")
    for cloud, q in cloud_table(estimates["records"]).items():
        e = next((r for k, r in q.items() if k.startswith("cloud_east_m")), None)
        n = next((r for k, r in q.items() if k.startswith("cloud_north_m")), None)
        if e is None or n is None or e["station"] != ref.name:
            continue
        xe = None if not e.get("ci95") else [[e["estimate"] - e["ci95"][0]], [e["ci95"][1] - e["estimate"]]]
        ye = None if not n.get("ci95") else [[n["estimate"] - n["ci95"][0]], [n["ci95"][1] - n["estimate"]]]
        ax.errorbar(e["estimate"], n["estimate"], xerr=xe, yerr=ye, fmt="rx", ms=9, mew=2, elinewidth=1, capsize=3)
        ax.annotate(cloud, (e["estimate"], n["estimate"]), color="r", xytext=(4, -10), textcoords="offset points",
                    fontsize=7)
    for cloud, (te, tn) in (truth_points or {}).items():
        ax.plot(te, tn, "o", mfc="none", mec="lime", ms=10, mew=2)
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(f"station {ref.name} on the plane at {base['estimate']:.0f} m ({base['method']}); "
                 "x estimate with 95 % interval" + (", o truth" if truth_points else ""), fontsize=8)
    return save_figure(fig, out), None


def md_table(rows: list, cols: list) -> str:
    """A Markdown table of dict rows."""
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(r.get(c, "-")) for c in cols) + " |" for r in rows]
    return "\n".join(lines)


def _fmt(v, nd=1):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{nd}f}"


def _value(r, nd=1):
    s = f"{_fmt(r.get('estimate'), nd)}"
    if r.get("sigma") is not None:
        s += f" ± {_fmt(r['sigma'], nd)}"
    return s


def write_field_report(scene_dir) -> Path:
    """``DIR/report.md`` (and ``DIR/report/*.png``) from ``estimates.json`` and the products; no truth read."""
    from allsky_core.pipeline.observation import load_observation  # noqa: PLC0415

    scene_dir = Path(scene_dir)
    est_path = scene_dir / "estimates.json"
    if not est_path.is_file():
        raise InputError(f"{est_path}: no estimates; run `allsky estimate {scene_dir}` first")
    try:
        estimates = json.loads(est_path.read_text())
        records = estimates["records"]
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{est_path}: not an estimates file ({type(exc).__name__}: {exc})") from None
    obs = load_observation(scene_dir)
    fig_dir = scene_dir / "report"
    cameras = {s.name: read_camera(scene_dir, s.name) for s in obs.stations}
    lines = [f"# Field report: `{estimates.get('scene')}`", "",
             "Estimated from the images and the field metadata alone (`allsky estimate`); every number "
             "carries its 1-sigma and what that sigma contains (`sigma_source`).", "",
             "## Stations and cloud masks", "", "| station | position | lens | frame (UTC) | cloud mask |",
             "|---|---|---|---|---|"]
    for st in obs.stations:
        mask_path = products_dir(scene_dir, st.name) / "cloud_mask_000.png"
        cell = "-"
        if mask_path.is_file():
            from allsky_core.io import read_image  # noqa: PLC0415

            p = overlay_figure(st.frames[0].image, read_image(mask_path), fig_dir / f"overlay_{st.name}.png")
            cell = f"![{st.name}]({p.relative_to(scene_dir).as_posix()})"
        lines.append(f"| {st.name} | {st.latitude_deg:.6f}, {st.longitude_deg:.6f}, {st.altitude_m:.1f} m | "
                     f"{st.lens_spec['projection']} {st.lens_spec['fov_deg']:g}° | {st.frames[0].utc} | {cell} |")
    lines += ["", "Red: cloud; dark: outside the classified sky (beyond the zenith cut, the sun's disc, "
              "obstacles).", "", "## Cameras", ""]
    cal_rows = []
    for r in records:
        if r["estimator"] == "calibration" and r["quantity"] in ("heading_deg", "tilt_deg", "zenith_u_px",
                                                                 "zenith_v_px", "horizon_radius_px"):
            cal_rows.append({"station": r["station"], "method": r["method"], "quantity": r["quantity"],
                             "value": _value(r, 2) if r["status"] == "ok" else "failed",
                             "source": (r.get("diagnostics") or {}).get("heading_source", r.get("sigma_source", "-"))
                             if r["quantity"] == "heading_deg" else r.get("sigma_source", "-")})
    lines += [md_table(cal_rows, ["station", "method", "quantity", "value", "source"]) if cal_rows
              else "_no calibration records_", "", "## Cloud fraction", ""]
    cf = [{"station": r["station"], "frame": r.get("frame", 0), "method": r["method"],
           "definition": (r.get("diagnostics") or {}).get("definition", r.get("definition", "-")),
           "value": _value(r, 3)}
          for r in records if r["estimator"] == "cloudiness" and r["status"] == "ok"]
    lines += [md_table(cf, ["station", "frame", "method", "definition", "value"]) if cf else "_none_", ""]
    lines += ["## Cloud bases for the scene", ""]
    scene = [{"method": r["method"], "stations": r["station"], "base [m]": _value(r, 0),
              "95 % interval": "-" if not r.get("ci95") else f"{r['ci95'][0]:.0f} – {r['ci95'][1]:.0f}",
              "sigma contains": r.get("sigma_source", "-")}
             for r in records if r["estimator"].startswith("cloud_base") and r.get("cloud") == "scene"
             and r["status"] == "ok"]
    lines += [md_table(scene, ["method", "stations", "base [m]", "95 % interval", "sigma contains"]) if scene
              else "_no cloud base_", "", "## Clouds", ""]
    rows = []
    for cloud, q in sorted(cloud_table(records).items()):
        for key, r in sorted(q.items()):
            rows.append({"cloud": cloud, "station": r["station"], "quantity (method)": key, "value": _value(r, 0),
                         "sigma contains": r.get("sigma_source", "-")})
    lines += [md_table(rows, ["cloud", "station", "quantity (method)", "value", "sigma contains"]) if rows
              else "_no located cloud_", ""]
    try:
        path, why = georef_map(scene_dir, estimates, obs, cameras, fig_dir / "cloud_map.png")
    except Exception as exc:  # noqa: BLE001 (the report says why the map is missing)
        path, why = None, f"{type(exc).__name__}: {exc}"
    lines += ["## Geo-referenced cloud map", "",
              f"![map]({path.relative_to(scene_dir).as_posix()})" if path else f"_{why}_", ""]
    failed = [{"estimator": r["estimator"], "method": r["method"], "station": r["station"],
               "reason": str(r.get("reason", "-")).replace("|", "/")[:300]}
              for r in records if r["status"] != "ok"]
    if failed:
        lines += ["## Estimators that gave no value", "", md_table(failed, ["estimator", "method", "station", "reason"]),
                  ""]
    return atomic_write_text(scene_dir / "report.md", "\n".join(lines) + "\n")
