"""Stage 7 of the field pipeline: cloud top height."""

from __future__ import annotations

from allsky_core.errors import InputError, NoDetectionError
from allsky_core.pipeline.context import Context, normalise, _geometry, _guard, _position


def _frame_masks(ctx: Context, a, b, method: str) -> dict:
    """The cloud masks the top estimators would segment for every cloud, made once per station pair.

    The same calls as the estimators' own (``mask_or_segment`` with their zenith limits, the
    location's sun disc), so the results are unchanged; they only spare a lookup of the frame's
    mask (a digest of the whole image) and its restriction to the view for each cloud.
    """
    mod = _geometry("cloudtop")
    from allsky_core.geometry._common import mask_or_segment  # noqa: PLC0415

    kw = ctx.geo_kw(a, location=True)
    seg = ctx.seg(a.name)

    def mask(st, zmax):
        return mask_or_segment(None, st.frames[0].image, getattr(ctx.camera(st.name), "camera", ctx.camera(st.name)),
                               seg, zmax, kw["utc"], _position(st), kw["sun_exclusion_deg"])

    try:
        if method == "xor_exclusion":
            return {"mask_a": mask(a, mod.XOR_ZENITH_MAX_DEG), "mask_b": mask(b, mod.XOR_ZENITH_MAX_DEG)}
        return {"mask": mask(a, mod.DIRECT_ZENITH_MAX_DEG)}
    except Exception:  # noqa: BLE001 (each cloud then segments, and reports the failure, itself)
        return {}


def _cloud_top_pair(ctx: Context, a, b, method: str) -> list:
    mod = _geometry("cloudtop")
    anchors = ctx.top_anchors.get(a.name, ctx.records)
    locs = [r for r in anchors if r["estimator"] == "cloud_location" and r["status"] == "ok"
            and r["quantity"] == "cloud_distance_m" and r["station"] == a.name]
    if not locs:
        raise InputError(f"station {a.name}: no located cloud to measure the top of")
    out, errors = [], []
    masks = _frame_masks(ctx, a, b, method)
    for loc in locs:
        base = loc["diagnostics"].get("cloud_base_altitude_m")
        try:
            if method == "xor_exclusion":
                est = mod.cloud_top_xor(a.frames[0].image, b.frames[0].image, ctx.camera(a.name), ctx.camera(b.name),
                                        _position(a), _position(b), base, loc["pixel"], cloud=loc["cloud"],
                                        segmentation=ctx.seg(a.name), **ctx.geo_kw(a, location=True), **masks,
                                        # cloud top: dome geometry and the base's sigma (cloudtop.py)
                                        geometry="dome",
                                        cloud_base_sigma_m=float(loc["diagnostics"].get("sigma_base_used_m") or 0.0))
            else:
                # cloud top: dome geometry with the cross-track width where the location has one (cloudtop.py)
                wid = next((r["estimate"] for r in anchors if r["estimator"] == "cloud_width"
                            and r["status"] == "ok" and r["method"] == "eq24_cross_track"
                            and r["station"] == a.name and r["cloud"] == loc["cloud"]), None)
                dome = {"cloud_base_altitude_m": base, "half_width_m": 0.5 * wid} if wid and base else {}
                est = mod.cloud_top_direct(a.frames[0].image, ctx.camera(a.name), _position(a), loc["pixel"],
                                           loc["estimate"], cloud=loc["cloud"], distance_sigma_m=loc["sigma"] or 0.0,
                                           segmentation=ctx.seg(a.name), **ctx.geo_kw(a, location=True), **masks,
                                           **dome)
        except Exception as exc:  # noqa: BLE001 (per-cloud failures are summarised below)
            errors.append(f"{loc['cloud']}: {type(exc).__name__}: {exc}")
            continue
        r = normalise(est.record(f"{a.name}+{b.name}" if method == "xor_exclusion" else a.name))
        r["diagnostics"]["cloud_base_altitude_m"] = base
        out.append(r)
    if not out:
        raise NoDetectionError(f"no cloud top measured ({'; '.join(errors)[:400]})")
    if errors:
        for r in out:
            r["diagnostics"]["failed_clouds"] = errors
    return out


def run_cloud_top(ctx: Context) -> None:
    if ctx.options.method == "thesis" or len(ctx.obs.stations) < 2:
        return
    a, b = ctx.obs.stations[0], ctx.obs.stations[1]
    _guard(ctx, "cloud_top", "xor_exclusion", f"{a.name}+{b.name}",
           lambda: _cloud_top_pair(ctx, a, b, "xor_exclusion"), quantity="cloud_top_altitude_m")
    _guard(ctx, "cloud_top", "direct_elevation", a.name,
           lambda: _cloud_top_pair(ctx, a, b, "direct_elevation"), quantity="cloud_top_altitude_m")


