"""``allsky plan``: predicted cloud-base and position uncertainty for a planned two-camera deployment.

Writes into ``--out``:

* ``plan_map.png`` - maps of σ(cloud base) and σ(horizontal position) over the
  sky at the lowest, middle and highest cloud base, for the chosen baseline;
* ``plan_baseline.png`` - median relative base σ vs baseline for each base
  height (the recommendation curve), and σ vs zenith angle across and along
  the baseline;
* ``plan.json`` - the inputs, the recommended baseline and per-height summaries.
"""

from __future__ import annotations

import math

import numpy as np

from allsky_core.errors import InputError
from allsky_core.io import atomic_directory, atomic_write_figure, atomic_write_json, normalize_output_path
from allsky_core.uncertainty import planning as pl

#: Grid points per axis of each map, smallest and largest [-].
GRID_RANGE = (3, 401)
#: Largest image size a plan accepts [px] (the scene schema's limit).
MAX_SIZE_PX = 16384


def _check_args(args) -> int:
    """Check the numbers of the command line before any work; returns the grid size."""
    for name in ("fov", "baseline", "base_min", "base_max", "tilt_sigma", "heading_sigma", "pixel_sigma",
                 "max_zenith"):
        v = getattr(args, name, None)
        if v is not None and not math.isfinite(float(v)):
            raise InputError(f"--{name.replace('_', '-')}: {v!r}: expected a finite number")
    grid = int(getattr(args, "grid", 41))
    lo, hi = GRID_RANGE
    if not lo <= grid <= hi:
        raise InputError(f"--grid: {grid}: expected {lo} to {hi} grid points per axis")
    if not 16 <= int(args.size) <= MAX_SIZE_PX:
        raise InputError(f"--size: {args.size}: expected an image size of 16 to {MAX_SIZE_PX} px")
    return grid


def _figures(spec, baseline, maps, choice, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(maps), figsize=(4.0 * len(maps), 7.2), dpi=90, squeeze=False)
    for j, m in enumerate(maps):
        ext = [m.east_m[0] / 1e3, m.east_m[-1] / 1e3, m.north_m[0] / 1e3, m.north_m[-1] / 1e3]
        for i, (arr, label) in enumerate(((m.sigma_base_m, "σ cloud base [m]"), (m.sigma_horizontal_m, "σ horizontal position [m]"))):
            ax = axes[i, j]
            im = ax.imshow(arr, origin="lower", extent=ext, cmap="viridis")
            ax.plot([0, baseline / 1e3], [0, 0], "r^", ms=7)
            ax.set_title(f"base {m.base_m:.0f} m: {label}", fontsize=8)
            ax.set_xlabel("east [km]", fontsize=8)
            ax.set_ylabel("north [km]", fontsize=8)
            ax.tick_params(labelsize=7)
            fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(
        f"{spec.projection} {spec.fov_deg:g}°, {spec.size_px} px, baseline {baseline:.0f} m; σ pixel {spec.pixel_sigma_px:g} px, "
        f"heading {spec.heading_sigma_deg:g}°, tilt {spec.tilt_sigma_deg:g}°", fontsize=9)
    fig.tight_layout()
    atomic_write_figure(fig, out / "plan_map.png")
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=90)
    ax = axes[0]
    if choice is not None:
        for j, h in enumerate(choice.bases_m):
            ax.plot(choice.baselines_m, choice.median_relative_sigma[:, j] * 100, "o-", ms=3, label=f"base {h:.0f} m")
        ax.axvline(choice.baseline_m, color="r", lw=1, label=f"recommended {choice.baseline_m:.0f} m")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("baseline [m]")
        ax.set_ylabel(f"median σ_base / base within {spec.max_zenith_deg:g}° [%]")
        ax.set_title("baseline choice (missing: < half of the sky measured)", fontsize=8)
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
    else:
        ax.axis("off")
        ax.text(0.5, 0.5, f"baseline given: {baseline:.0f} m", ha="center")
    ax = axes[1]
    zen = np.linspace(0.0, spec.max_zenith_deg, 36)
    for m in maps:
        h = m.base_m
        r = h * np.tan(np.radians(zen))
        for name, (de, dn), ls in (("across", (0.0, 1.0), "-"), ("along", (1.0, 0.0), "--")):
            pts = np.stack([0.5 * baseline + de * r, dn * r, np.full_like(r, h)], axis=-1)
            za = np.degrees(np.arctan2(np.hypot(pts[:, 0], pts[:, 1]), h))
            zb = np.degrees(np.arctan2(np.hypot(pts[:, 0] - baseline, pts[:, 1]), h))
            ok = (za <= spec.max_zenith_deg) & (zb <= spec.max_zenith_deg)
            if ok.sum() < 2:
                continue
            res = pl.predict_points(spec, baseline, pts[ok])
            ax.plot(zen[ok], res.sigma[:, 2] / h * 100, ls, label=f"base {h:.0f} m, {name} baseline")
    ax.set_xlabel("zenith angle from the midpoint [deg]")
    ax.set_ylabel("σ_base / base [%]")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("relative base σ across (solid) and along (dashed) the baseline", fontsize=8)
    fig.tight_layout()
    atomic_write_figure(fig, out / "plan_baseline.png")
    plt.close(fig)


def run(args) -> int:
    grid = _check_args(args)
    spec = pl.PlanSpec(
        projection=args.projection,
        fov_deg=float(args.fov),
        size_px=int(args.size),
        pixel_sigma_px=float(args.pixel_sigma),
        heading_sigma_deg=float(args.heading_sigma),
        tilt_sigma_deg=float(args.tilt_sigma),
        base_min_m=float(args.base_min),
        base_max_m=float(args.base_max),
        max_zenith_deg=float(getattr(args, "max_zenith", 70.0)),
    )
    out = normalize_output_path(args.out)
    from allsky_core.io import check_replaceable  # noqa: PLC0415

    check_replaceable(out, "plan", bool(getattr(args, "force", False)))
    choice = None
    if args.baseline is None:
        choice = pl.recommend_baseline(spec)
        baseline = choice.baseline_m
    else:
        baseline = float(args.baseline)
        spec.rig(baseline)  # validates
    bases = sorted({spec.base_min_m, math.sqrt(spec.base_min_m * spec.base_max_m), spec.base_max_m})
    maps = [pl.predict_map(spec, baseline, h, grid) for h in bases]
    doc = {
        "format": "allsky-plan/1",
        "spec": spec.to_dict(),
        "baseline_m": baseline,
        "baseline_recommended": choice is not None,
        "objective": "minimise over baselines the largest (over base heights) median sigma_base/base within "
                     f"{spec.max_zenith_deg:g} deg of the midpoint's zenith; points outside {spec.max_zenith_deg:g} deg "
                     "of either camera count as unmeasured (infinite)",
        "summaries": [m.summary() for m in maps],
    }
    if choice is not None:
        doc["candidates"] = [
            {"baseline_m": float(b), "objective": (float(o) if np.isfinite(o) else None),
             "median_relative_sigma_base": [float(v) if np.isfinite(v) else None for v in row],
             "coverage": [float(c) for c in cov]}
            for b, o, row, cov in zip(choice.baselines_m, choice.objective, choice.median_relative_sigma, choice.coverage)
        ]
        doc["bases_evaluated_m"] = [float(h) for h in choice.bases_m]
    with atomic_directory(out, verb="plan", force=bool(getattr(args, "force", False))) as tmp:
        _figures(spec, baseline, maps, choice, tmp)
        atomic_write_json(tmp / "plan.json", doc)
    print(f"baseline {baseline:.0f} m{' (recommended)' if choice is not None else ''}")
    for s in doc["summaries"]:
        if s["points"]:
            print(f"  base {s['base_m']:7.0f} m: median σ_base {s['median_sigma_base_m']:7.1f} m "
                  f"({100 * s['median_relative_sigma_base']:.1f} %), median σ_horizontal {s['median_sigma_horizontal_m']:7.1f} m, "
                  f"coverage {100 * s['coverage']:.0f} %"
                  + (f", {100 * s['fraction_beyond_first_order_limit']:.0f} % of points beyond the first-order limit "
                     f"(relative σ > {100 * pl.FIRST_ORDER_LIMIT:.0f} %: skewed, heavy-tailed base; "
                     f"first-order σ below the sample σ, use propagation='auto')"
                     if s["fraction_beyond_first_order_limit"] > 0 else ""))
        else:
            print(f"  base {s['base_m']:7.0f} m: no point within {spec.max_zenith_deg:g} deg of both cameras")
    print(f"wrote {out / 'plan_map.png'}, {out / 'plan_baseline.png'}, {out / 'plan.json'}")
    return 0
