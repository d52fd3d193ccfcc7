"""Study plots and the Markdown report (figures plus median/P95 error tables)."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from allsky_core.pipeline.io import atomic_write_bytes, atomic_write_text
from synth.paths import REPO_ROOT

CLOUD_BASE = "cloud_base_altitude_m"
CALIBRATION = ("zenith_u_px", "zenith_v_px", "horizon_radius_px", "heading_deg", "tilt_deg")
GEOMETRY = ("cloud_base_altitude_m", "cloud_distance_m", "cloud_east_m", "cloud_north_m", "cloud_width_m",
            "cloud_top_altitude_m", "distance_per_height")


def _plt():
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def _lens_col(df):
    return "projection" if "projection" in df.columns else None


def _label(df):
    return (df["estimator"].astype(str) + "/" + df["method"].astype(str)).rename("estimator_method")


def _varies(df, col) -> bool:
    return col in df.columns and df[col].dropna().nunique() > 1


def _panel_label(df):
    """Panel key of a record: ``estimator/method``; a calibration record of the case's own preset
    (``auto``, ``auto+compass``, ``auto+partner``, ``level``, ...) is plain ``calibration`` when
    the study varies the preset, so that the presets' calibration errors share a panel, one line each."""
    em = _label(df)
    if _varies(df, "preset"):
        preset = df["preset"].astype(str)
        own = (df["estimator"] == "calibration") & ((df["method"] == preset)
                                                   | (df["method"] == preset + "+compass")
                                                   | (df["method"] == preset + "+partner"))
        em = em.where(~own, "calibration")
    return em


def _ok(df):
    if df.empty or "status" not in df:
        return df.iloc[0:0]
    return df[(df["status"] == "ok") & df["error"].notna()]


def _metric(sub):
    """|rel_error| where defined, else |error| (with its unit from the quantity name), per record.

    A quantity has a relative error for all of its records or for none (heading, tilt and the
    zenith pixel have none), so a panel of one quantity never mixes the two.
    """
    rel = sub["rel_error"].abs()
    return rel.where(sub["rel_error"].notna(), sub["error"].abs())


LENS_COLOURS = {"equidistant": "C0", "equisolid": "C1", "orthographic": "C2", "stereographic": "C3",
                "polynomial": "C4", "rectilinear": "C5"}


def _panels(d, quantities, max_panels: int = 12, value: str | None = None):
    """(quantity, estimator/method) panels that have data, in quantity order.

    With ``value``, a panel whose records have no finite ``value`` is left out (an empty
    panel says nothing); at most ``max_panels``.
    """
    out = []
    for q in quantities:
        dq = d[d["quantity"] == q]
        for em in sorted(set(dq["em"])):
            if value is not None:
                v = dq.loc[dq["em"] == em, value].astype(float)
                if not np.isfinite(v).any():
                    continue
            out.append((q, em))
    return out[:max_panels]


def _grid(plt, n, w=4.2, h=3.3, ncols=4):
    ncols = min(ncols, n)
    nrows = int(math.ceil(n / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(w * ncols, h * nrows), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    return fig, axes.ravel()


PRESET_COLOURS = {"auto": "C0", "level": "C3", "thesis": "C2"}
PRESET_STYLES = {"auto": "-", "level": "--", "thesis": "-."}


def _group_key(d):
    """Column the lines of a panel are grouped by (lens, estimate preset or both; None: one line) and
    the (colour, linestyle) of a group."""
    lens = _lens_col(d)
    preset = "preset" if _varies(d, "preset") else None
    if lens and preset:
        d["lens_preset"] = d[lens].astype(str) + "/" + d[preset].astype(str)
        return "lens_preset", (lambda g: (LENS_COLOURS.get(str(g).split("/")[0]),
                                          PRESET_STYLES.get(str(g).split("/")[-1], "-")))
    if preset:
        return preset, (lambda g: (PRESET_COLOURS.get(str(g)), "-"))
    return lens, (lambda g: (LENS_COLOURS.get(str(g), None), "-"))


def plot_vs_factor(df, factor: str, quantities, path: Path, title: str, xlabel: str, max_panels: int = 12):
    """Median |relative error| (or |error|) vs a factor: one panel per quantity and estimator with data,
    one line per lens and/or estimate preset (when the study varies them); empty panels are left out."""
    plt = _plt()
    d = _ok(df)
    d = d[d["quantity"].isin(quantities)] if not d.empty else d
    if d.empty or factor not in d.columns:
        return None
    d = d.assign(em=_panel_label(d), m=_metric(d))
    panels = _panels(d, quantities, max_panels=max_panels, value="m")
    if not panels:
        return None
    fig, axes = _grid(plt, len(panels))
    lens, style = _group_key(d)
    for ax, (q, em) in zip(axes, panels):
        dq = d[(d["quantity"] == q) & (d["em"] == em)]
        rel = dq["rel_error"].notna().any()
        for key, g in (dq.groupby(lens) if lens else [("all", dq)]):
            g = g[np.isfinite(g["m"].astype(float))]
            if g.empty:
                continue
            s = g.groupby(factor)["m"].median().sort_index()
            lo = g.groupby(factor)["m"].quantile(0.95).sort_index()
            scale = 100 if rel else 1
            colour, ls = style(key)
            ax.plot(s.index.astype(float), s.values * scale, "o" + ls, ms=3, color=colour, label=str(key))
            ax.plot(lo.index.astype(float), lo.values * scale, ":", color=colour, lw=0.8)
        ax.set_xlabel(xlabel, fontsize=8)
        unit = " [deg]" if q.endswith("_deg") else " [px]" if q.endswith("_px") else ""
        ax.set_ylabel("|relative error| [%]" if rel else f"|error|{unit}", fontsize=8)
        ax.set_title(f"{q}\n{em}", fontsize=8)
        ax.grid(alpha=0.3)
        if (dq["m"] > 0).any() and dq["m"].max() / max(dq["m"][dq["m"] > 0].min(), 1e-12) > 30:
            ax.set_yscale("log")
        ax.legend(fontsize=6)
    fig.suptitle(f"{title} (solid: median, dotted: P95)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_vs_zenith(df, path: Path):
    """Relative error vs the zenith angle of the scored pixel: one panel per quantity and estimator."""
    plt = _plt()
    d = _ok(df)
    if d.empty or "zenith_deg" not in d:
        return None
    d = d[d["quantity"].isin(GEOMETRY) & d["zenith_deg"].notna() & d["rel_error"].notna()]
    if d.empty:
        return None
    d = d.assign(em=_panel_label(d))
    panels = _panels(d, GEOMETRY, value="rel_error")
    if not panels:
        return None
    fig, axes = _grid(plt, len(panels))
    lens, style = _group_key(d)
    for ax, (q, em) in zip(axes, panels):
        dq = d[(d["quantity"] == q) & (d["em"] == em)]
        for key, g in (dq.groupby(lens) if lens else [("all", dq)]):
            ax.scatter(g["zenith_deg"], 100 * g["rel_error"], s=8, alpha=0.7, color=style(key)[0], label=str(key))
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel("zenith angle of the cloud pixel [deg]", fontsize=8)
        ax.set_ylabel("relative error [%]", fontsize=8)
        ax.set_title(f"{q}\n{em}", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.suptitle("error vs zenith angle", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_bias(df, path: Path, quantities=("distance_per_height", "cloud_base_altitude_m", "cloud_distance_m",
                                           "cloud_width_m", "cloud_top_altitude_m")):
    """Median signed relative error (bias) per lens, one bar per estimator/method, one panel per quantity."""
    plt = _plt()
    d = _ok(df)
    if d.empty:
        return None
    d = d[d["quantity"].isin(quantities) & d["rel_error"].notna()]
    if d.empty:
        return None
    em = _label(d)
    if _varies(d, "preset"):
        em = em + " [" + d["preset"].astype(str) + "]"
    d = d.assign(em=em)
    lens = _lens_col(d)
    qs = [q for q in quantities if q in set(d["quantity"])]
    fig, axes = _grid(plt, len(qs), w=5.2, h=3.8, ncols=2)
    for ax, q in zip(axes, qs):
        dq = d[d["quantity"] == q]
        lenses = sorted(set(dq[lens])) if lens else ["all"]
        ems = sorted(set(dq["em"]))
        width = 0.8 / max(len(ems), 1)
        for i, em in enumerate(ems):
            vals = []
            for L in lenses:
                g = dq[(dq["em"] == em) & ((dq[lens] == L) if lens else True)]
                vals.append(100 * g["rel_error"].median() if len(g) else np.nan)
            ax.bar(np.arange(len(lenses)) + (i - (len(ems) - 1) / 2) * width, vals, width, label=em)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xticks(range(len(lenses)), lenses, fontsize=7)
        ax.set_ylabel("median signed relative error [%]", fontsize=8)
        ax.set_title(q, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=6)
    fig.suptitle("bias per lens (median of estimate - truth, relative)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_calibration(df, path: Path):
    """Calibration residuals (estimate - truth) per parameter, per lens and method."""
    plt = _plt()
    d = _ok(df)
    d = d[d["quantity"].isin(CALIBRATION)] if not d.empty else d
    if d.empty:
        return None
    d = d.assign(em=_label(d))
    qs = [q for q in CALIBRATION if q in set(d["quantity"])]
    lens = _lens_col(d)
    fig, axes = plt.subplots(1, len(qs), figsize=(3.6 * len(qs), 3.6), squeeze=False)
    for ax, q in zip(axes[0], qs):
        dq = d[d["quantity"] == q]
        keys, data = [], []
        for key, g in dq.groupby(["em"] + ([lens] if lens else [])):
            key = key if isinstance(key, tuple) else (key,)
            keys.append("\n".join(str(k) for k in key))
            data.append(g["error"].values)
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(keys) + 1), keys, fontsize=5, rotation=60)
        ax.axhline(0, color="k", lw=0.5)
        unit = "deg" if q.endswith("_deg") else "px"
        ax.set_title(f"{q} residual [{unit}]", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle("calibration residuals (estimate - truth)", fontsize=10)
    return _save(fig, path)


#: Quantities of the mounting-error figures and tables, in panel order.
MOUNTING = ("cloud_base_altitude_m", "cloud_distance_m", "cloud_east_m", "cloud_north_m", "tilt_deg", "heading_deg",
            "zenith_u_px", "zenith_v_px", "distance_per_height", "cloud_width_m", "cloud_top_altitude_m")


#: Image, render and cloud-shape factors that get a table of their own in the report (per cloud representation
#: where the study varies it too), and the quantities of those tables.
IMAGE_FACTORS = ("size", "spp", "noise", "cloud_texture", "base_rounding", "representation")
IMAGE_QUANTITIES = GEOMETRY + ("heading_deg", "tilt_deg", "zenith_u_px", "zenith_v_px")

#: Estimate options that get a table of their own too, and split the mounting-error tables.
OPTION_FACTORS = ("partner_heading",)


def factor_table(df, factor: str, quantities=MOUNTING[:6]):
    """Median |relative error| [%] (|error| in the quantity's unit where it has no relative error)
    per quantity, estimator/method and estimate preset (rows) and value of ``factor`` (columns).

    Calibration records of each case's own preset are labelled ``calibration`` (see
    :func:`_panel_label`); the last column ``n`` counts the records of the row.
    """
    import pandas as pd  # noqa: PLC0415

    d = _ok(df)
    if d.empty or factor not in d.columns:
        return pd.DataFrame()
    d = d[d["quantity"].isin(quantities)]
    if d.empty:
        return pd.DataFrame()
    d = d.assign(em=_panel_label(d), m=_metric(d), preset=d["preset"] if "preset" in d else "auto")
    rows = []
    for q in [q for q in quantities if q in set(d["quantity"])]:
        dq = d[d["quantity"] == q]
        rel = dq["rel_error"].notna().any()
        unit = "%" if rel else ("deg" if q.endswith("_deg") else "px" if q.endswith("_px") else "")
        for (em, preset), g in dq.groupby(["em", "preset"], sort=True):
            med = g.groupby(factor)["m"].median() * (100 if rel else 1)
            row = {"quantity": q, "estimator/method": em, "preset": preset, "unit": unit}
            for v in sorted(d[factor].dropna().unique()):
                row[f"{factor}={v:g}" if isinstance(v, (int, float)) else f"{factor}={v}"] = float(med.get(v, math.nan))
            row["n"] = len(g)
            rows.append(row)
    return pd.DataFrame(rows)


def median_interval(values, level: float = 0.95, n_boot: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """Median of ``values`` and its percentile-bootstrap interval at ``level`` (resampling the values).

    NaN values are left out; all NaN (or none) gives NaNs. The seed is fixed, so a report is
    reproducible.
    """
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan, math.nan
    boots = np.median(v[np.random.default_rng(seed).integers(0, v.size, (n_boot, v.size))], axis=1)
    tail = (1.0 - level) / 2.0
    return float(np.median(v)), float(np.quantile(boots, tail)), float(np.quantile(boots, 1.0 - tail))


def summary_table(df):
    """Median and P95 of |error| and |relative error|, and the median signed relative error (bias),
    per estimator, method, quantity, lens and (when the study varies it) estimate preset.

    ``median_abs_rel_error_ci95_pct`` is the 95 % bootstrap interval of the median |relative
    error| over the group's records (:func:`median_interval`): with a few clouds per cell it is
    wide, and a goal inside it is neither met nor missed.
    """
    import pandas as pd  # noqa: PLC0415

    d = _ok(df)
    if d.empty:
        return pd.DataFrame()
    lens = _lens_col(d)
    keys = ["estimator", "method", "quantity"] + ([lens] if lens else []) + (["preset"] if _varies(d, "preset") else [])

    def agg(g):
        e, r = g["error"].abs(), g["rel_error"]
        _, lo, hi = median_interval(100 * r.abs().to_numpy(float))
        return pd.Series({
            "n": len(g),
            "median_abs_error": e.median(), "p95_abs_error": e.quantile(0.95),
            "median_abs_rel_error_pct": 100 * r.abs().median() if r.notna().any() else math.nan,
            "median_abs_rel_error_ci95_pct": f"{lo:.3g}-{hi:.3g}" if np.isfinite(lo) else "-",
            "p95_abs_rel_error_pct": 100 * r.abs().quantile(0.95) if r.notna().any() else math.nan,
            "median_rel_bias_pct": 100 * r.median() if r.notna().any() else math.nan,
            "ci95_coverage_pct": 100 * g["covered"].dropna().astype(bool).mean() if g["covered"].notna().any()
            else math.nan,
            # records on a region where true clouds touch (a segmentation merge, see synth.harness.score)
            "merged_pct": 100 * g["merged"].dropna().astype(bool).mean()
            if "merged" in g and g["merged"].notna().any() else math.nan,
        })

    return d.groupby(keys, dropna=False).apply(agg, include_groups=False).reset_index()


def _md_table(df, floatfmt="{:.3g}") -> str:
    if df is None or df.empty:
        return "_(no scored records)_\n"
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, row in df.iterrows():
        cells = []
        for c in cols:
            v = row[c]
            if isinstance(v, float):
                cells.append("-" if not np.isfinite(v) else floatfmt.format(v))
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _shown_path(source: str) -> str:
    """A scene file inside this repository relative to its root (reports do not name the machine's folders)."""
    try:
        return Path(source).resolve().relative_to(REPO_ROOT).as_posix()
    except (ValueError, OSError):
        return source


def write_study_report(out_dir, spec, cases) -> Path:
    """Plots and ``report.md`` of a study folder (from its rebuilt results table)."""
    import pandas as pd  # noqa: PLC0415

    from synth.harness.results import cases_frame, load_case_records, results_frame  # noqa: PLC0415

    out = Path(out_dir)
    recs = load_case_records(out, cases)
    df = results_frame(recs)
    fig_dir = out / "figures"
    figs = []
    if not df.empty and "quantity" in df:
        if "cloud_base_m" in df:
            figs.append(("Error vs cloud-base altitude, per lens", plot_vs_factor(
                df, "cloud_base_m", [q for q in GEOMETRY if q != "cloud_east_m" and q != "cloud_north_m"],
                fig_dir / "error_vs_cloud_base.png", "error vs cloud-base altitude per lens",
                "cloud base above the site [m]")))
        figs.append(("Error vs zenith angle", plot_vs_zenith(df, fig_dir / "error_vs_zenith.png")))
        if "baseline_m" in df:
            figs.append(("Error vs baseline", plot_vs_factor(df, "baseline_m", [q for q in GEOMETRY],
                                                             fig_dir / "error_vs_baseline.png",
                                                             "error vs baseline", "baseline [m]")))
        for f, lab in (("tilt_deg", "tilt (levelling error) [deg]"), ("heading_deg", "heading error [deg]")):
            if f in df:
                figs.append((f"Error vs mounting error ({f})", plot_vs_factor(
                    df, f, list(MOUNTING) + [q for q in GEOMETRY + CALIBRATION if q not in MOUNTING],
                    fig_dir / f"error_vs_{f}.png", f"error vs mounting error ({f})", lab, max_panels=16)))
        figs.append(("Bias per lens", plot_bias(df, fig_dir / "bias_per_lens.png")))
        figs.append(("Calibration residuals", plot_calibration(df, fig_dir / "calibration_residuals.png")))
    summ = summary_table(df) if not df.empty and "quantity" in df else pd.DataFrame()
    if not summ.empty:
        atomic_write_text(out / "summary.csv", summ.to_csv(index=False))
    cf = cases_frame(recs)
    n_fail = int((cf["status"] != "ok").sum()) if not cf.empty else 0
    lines = [f"# Study `{spec.name}`" + (f" (profile `{spec.profile}`)" if spec.profile else ""), "",
             spec.description.strip(), "",
             f"Base scene: `{_shown_path(spec.scene_source)}`. Factors: "
             + ", ".join(f"`{k}` = {v}" for k, v in spec.factors.items()) + ".",
             f"Render settings: {spec.render or 'scene defaults'}; fixed overrides: {spec.fixed or 'none'}; "
             f"estimate options: {spec.estimate or 'defaults'}.", "",
             f"Cases: {len(cases)} in the study, {len(recs)} finished, {n_fail} failed.", ""]
    if not cf.empty:
        t = cf[["render_s", "estimate_s", "score_s", "peak_rss_mb"]].astype(float)
        lines += [f"Median time per case: render {t['render_s'].median():.2f} s, estimate "
                  f"{t['estimate_s'].median():.2f} s, score {t['score_s'].median():.2f} s; "
                  f"largest worker peak RSS {t['peak_rss_mb'].max():.0f} MB.", ""]
    lines += ["## Summary: median and P95 error per estimator and lens", "",
              "Relative errors are against the height above the station (altitudes) or the true value "
              "(distances, widths, radii, fractions); `median_rel_bias_pct` is the median signed relative "
              "error; `merged_pct` the share of per-cloud records on an image region where true clouds touch "
              "(the segmentation cannot separate them; scored against the cloud at the record's pixel).", "",
              _md_table(summ)]
    if not df.empty and "quantity" in df:
        split = next((o for o in OPTION_FACTORS if o in df and df[o].nunique() > 1), None)
        for f in ("tilt_deg", "heading_deg"):
            if f not in df or df[f].nunique() < 2:
                continue
            groups = [("", df)] if split is None else [(f", {split} = {v}", g) for v, g in df.groupby(split)]
            for suffix, g in groups:
                ft = factor_table(g, f)
                if not ft.empty:
                    lines += [f"## Error vs mounting error ({f}){suffix}", "",
                              f"Median |relative error| [%] (heading and tilt: median |error| [deg]) per value of "
                              f"`{f}`, over the other factors; `preset` is the estimate preset: `auto` estimates "
                              "the mount (heading from the sun, tilt from the horizon where the field of view "
                              "shows it), `level` assumes a level, north-up mount, `thesis` the thesis's "
                              "estimators on a level, north-up mount. The thesis found the inclination the "
                              "dominant uncertainty (section 1.4).", "", _md_table(ft)]
        for f in IMAGE_FACTORS + OPTION_FACTORS:
            if f not in df or df[f].nunique() < 2:
                continue
            groups = [("", df)]
            if f != "representation" and "representation" in df and df["representation"].nunique() > 1:
                groups = [(f", {r} clouds", g) for r, g in df.groupby("representation")]
            for suffix, g in groups:
                ft = factor_table(g, f, quantities=IMAGE_QUANTITIES)
                if not ft.empty:
                    lines += [f"## Error vs {f}{suffix}", "",
                              f"Median |relative error| [%] (heading, tilt, zenith pixel: median |error| [deg], "
                              f"[px]) per value of `{f}`, over the other factors.", "", _md_table(ft)]
    d = _ok(df) if not df.empty and "quantity" in df else df.iloc[0:0]
    if not d.empty and "quantity" in d and (d["quantity"] == "distance_per_height").any():
        dd = d[d["quantity"] == "distance_per_height"].assign(em=_label(d))
        lens = _lens_col(dd)
        if lens:
            piv = (dd.groupby([lens, "em"])["rel_error"].median() * 100).unstack("em").reset_index()
        else:
            piv = (dd.groupby("em")["rel_error"].median() * 100).to_frame().T.reset_index(drop=True)
        lines += ["## Distance bias of the calibrated projection at a known cloud base", "",
                  "Median signed relative error [%] of `distance_per_height` = tan(zenith angle) that each "
                  "calibration assigns to probe pixels at 10-70 deg, against the true lens: the error a "
                  "horizontal distance gets from the projection model alone (thesis section 3.1.2.2).", "",
                  _md_table(piv)]
    if not df.empty and "integrity" in df and df["integrity"].notna().any():
        from synth.harness.integrity import format_table as integrity_format, integrity_table  # noqa: PLC0415

        rows = df.where(df.notna(), None).to_dict("records")
        lines += ["## Integrity: coverage, z, protection levels", "",
                  "Per estimator, method and quantity (`synth/harness/integrity.py`): 95 % coverage of the claimed "
                  "intervals (flag not `unavailable`), |z| distribution, counts beyond 5 sigma (all claimed / flagged "
                  "`ok`), the flags, and for the protection levels the hazardously misleading information (`hmi`: "
                  "error beyond the PL while available) and the availability, with and without the alert limit.", "",
                  integrity_format(integrity_table(rows)), ""]
    if not df.empty and "status" in df and "estimator" in df:
        fails = df[df["status"] == "failed"]
        if not fails.empty:
            fr = fails.groupby(["estimator", "method", "reason"], dropna=False).size().reset_index(name="records")
            lines += ["## Estimators that failed", "", _md_table(fr)]
    if not cf.empty and (cf["status"] != "ok").any():
        bad = cf[cf["status"] != "ok"][["case_id", "status", "reason"]]
        lines += ["## Cases that failed", "", _md_table(bad)]
    lines += ["## Figures", ""]
    for title, p in figs:
        if p is None:
            lines += [f"* {title}: no data for this study.", ""]
        else:
            lines += [f"### {title}", "", f"![{title}]({p.relative_to(out).as_posix()})", ""]
    lines += ["Results table: `results.csv`" + (" and `results.parquet`" if (out / "results.parquet").exists()
                                               else "") + "; one row per case: `cases.csv`.", ""]
    return atomic_write_text(out / "report.md", "\n".join(lines))
