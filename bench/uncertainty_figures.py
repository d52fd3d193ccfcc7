"""Reproduce the thesis's fig. 1.10-1.12 (seed 000, section 1.4) and the full-covariance versions.

Writes PNGs to renders/studies/uncertainty/ (or --out) and prints the
figures quoted in the report (minimum of the relative uncertainty, ratio of
the thesis's σr to the full-Jacobian σr).

    .venv/bin/python bench/uncertainty_figures.py [--out DIR]
"""

from __future__ import annotations

import argparse
import math
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from allsky_core.lens import Lens  # noqa: E402
from allsky_core.uncertainty import thesis as th  # noqa: E402

FOV_DEG = 190.0  # the thesis's Kodak SP360
N_PIXELS = (320, 640, 960, 1260)
Z_M = 1000.0


def fig_1_10(out):
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    for n in N_PIXELS:
        incl, res = th.pixel_footprint(FOV_DEG, n, altitude_m=1.0, max_zenith_deg=89.5)
        ax.plot(incl, res, label=f"N = {n} px (Δφ = {th.angular_resolution_deg(FOV_DEG, n):.3f}°)")
    ax.set_yscale("log")
    ax.set_xlabel("inclination (zenith) angle φ [deg]")
    ax.set_ylabel("characteristic resolution res/z [-]")
    ax.set_title(f"Fig. 1.10: pixel footprint, eq. 1.21-1.22 (FOV {FOV_DEG:g}°)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig_1_10_resolution.png")
    plt.close(fig)


def fig_1_11(out):
    phi = np.radians(np.linspace(0.5, 80.0, 160))
    theta = np.radians(np.arange(0.0, 360.0, 7.5))
    P, T = np.meshgrid(phi, theta)
    r = Z_M * np.tan(P)
    cases = [("0.1 %", 0.001), ("1 %", 0.01), ("10 %", 0.1)]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=100, sharey=True)
    for label, p in cases:
        s_t = th.sigma_r_thesis(Z_M, P, T, p * Z_M, p * T, p * P)
        s_f = th.sigma_r_full(Z_M, P, p * Z_M, p * P)
        l = axes[0].plot(r.ravel(), s_t.ravel(), ".", ms=1.5, label=f"{label} of each variable")[0]
        axes[1].plot(r[0], s_f[0], color=l.get_color(), label=f"{label} of each variable")
    bg = dict(sigma_altitude_m=0.001 * Z_M, sigma_theta_rad=math.radians(1.0), sigma_zenith_rad=math.radians(1.0))
    s_t = th.sigma_r_thesis(Z_M, P, T, bg["sigma_altitude_m"], bg["sigma_theta_rad"], bg["sigma_zenith_rad"])
    s_f = th.sigma_r_full(Z_M, P, bg["sigma_altitude_m"], bg["sigma_zenith_rad"])
    axes[0].plot(r.ravel(), s_t.ravel(), "k.", ms=1.5, label="best guess (σz 0.1 %, σθ = σφ = 1°)")
    axes[1].plot(r[0], s_f[0], "k", label="best guess (σz 0.1 %, σφ = 1°)")
    axes[0].set_title("Fig. 1.11 as in the thesis: eq. 1.27 + 1.26b\n(σx, σy independent; dots: all azimuths)", fontsize=9)
    axes[1].set_title("Full Jacobian of r = z tan φ\n(azimuth drops out)", fontsize=9)
    for ax in axes:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"distance r from the camera's foot point [m] (z = {Z_M:g} m)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("σr [m]")
    fig.tight_layout()
    fig.savefig(out / "fig_1_11_sigma_r.png")
    plt.close(fig)


def fig_1_12(out):
    phi = np.radians(np.linspace(1.0, 85.0, 300))
    r = Z_M * np.tan(phi)
    kw = dict(sigma_altitude_m=100.0, sigma_theta_rad=math.radians(1.0), sigma_zenith_rad=math.radians(1.0))
    t_terms = th.sensitivity_terms_thesis(Z_M, phi, math.radians(45.0), **kw)
    f_terms = th.sensitivity_terms_full(Z_M, phi, **kw)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=100, sharey=True)
    styles = {"altitude": ("b+", "z (σz = 100 m), eq. 1.30"), "azimuth": ("g^", "θ (σθ = 1°), eq. 1.31"),
              "zenith": ("rx", "φ (σφ = 1°), eq. 1.32"), "total": ("k-", "total, eq. 1.29")}
    for ax, terms in ((axes[0], t_terms), (axes[1], f_terms)):
        for key, (st, label) in styles.items():
            s_star, r_star = th.characteristic(terms[key], r, Z_M)
            if np.all(s_star == 0):
                continue
            ax.plot(r_star, s_star, st, ms=3, markevery=12, label=label)
        for n, ls in ((1260, ":"), (320, "--")):
            incl, res = th.pixel_footprint(FOV_DEG, n, Z_M, 85.0)
            rr = Z_M * np.tan(np.radians(incl))
            ax.plot(rr / Z_M, res / rr, "0.4", ls=ls, label=f"resolution res/r, N = {n}")
        ax.axvline(1.0, color="0.7", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylim(1e-3, 10)
        ax.set_xlabel("characteristic distance r* = r / z [-] (r* = 1 at 45°)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("characteristic uncertainty σr* = σr / r [-]")
    axes[0].set_title("Fig. 1.12 as in the thesis (eq. 1.29-1.33), at θ = 45°", fontsize=9)
    axes[1].set_title("Full Jacobian: no azimuth term, any θ", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "fig_1_12_sensitivity.png")
    plt.close(fig)


def fig_thesis_vs_full(out):
    theta = np.radians(np.linspace(0, 360, 361))
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    kw = dict(sigma_altitude_m=100.0, sigma_theta_rad=math.radians(1.0), sigma_zenith_rad=math.radians(1.0))
    ratios = {}
    for zen in (20.0, 45.0, 70.0):
        p = math.radians(zen)
        st = th.sigma_r_thesis(Z_M, p, theta, **kw)
        sf = th.sigma_r_full(Z_M, p, kw["sigma_altitude_m"], kw["sigma_zenith_rad"])
        # Same σr from the 2x2 covariance of (x, y), i.e. keeping the correlation of x and y.
        cov = np.diag([kw["sigma_altitude_m"] ** 2, kw["sigma_theta_rad"] ** 2, kw["sigma_zenith_rad"] ** 2])
        s2 = np.array([th.position_covariance_full(Z_M, p, t, cov)[1] for t in theta[::30]])
        assert np.allclose(s2, sf)
        ax.plot(np.degrees(theta), st / sf, label=f"φ = {zen:g}°")
        ratios[zen] = (float((st / sf).min()), float((st / sf).max()))
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("azimuth θ [deg]")
    ax.set_ylabel("σr (thesis, eq. 1.26b) / σr (full Jacobian) [-]")
    ax.set_title("Independent-quadrature vs full propagation\n(σz = 100 m, σθ = σφ = 1°, z = 1000 m)", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "thesis_vs_full_sigma_r.png")
    plt.close(fig)
    return ratios


def fig_minimum(out):
    phi = np.radians(np.linspace(1.0, 85.0, 400))
    one = math.radians(1.0)
    models = {"σφ = 1° (constant)": dict(sigma_zenith_rad=one)}
    models["σφ = 1°, σz/z = 10 %"] = dict(sigma_zenith_rad=one, relative_sigma_altitude=0.1)
    for proj, fov in (("equidistant", 190), ("equisolid", 190), ("orthographic", 180), ("stereographic", 190)):
        lens = Lens.from_fov(proj, fov, 512.0, 1024, 1024)
        models[f"{proj}, 0.5 px"] = dict(
            sigma_zenith_rad=(lambda p, L=lens: th.sigma_zenith_from_pixel(L.projection, p, L.f_px, 0.5))
        )
    models["σφ = 10 % of φ (fig. 1.11)"] = dict(sigma_zenith_rad=lambda p: 0.1 * p)
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=100)
    minima = {}
    styles = ["-", "-", ":", "-", "-", "-", "-"]
    for (label, kw), ls in zip(models.items(), styles):
        y = th.relative_sigma_r(phi, **kw)
        zmin = th.zenith_of_minimum_relative_sigma(**kw)
        minima[label] = zmin
        ax.plot(np.degrees(phi), y / np.nanmin(y), ls=ls, lw=2 if ls == ":" else 1.2, label=f"{label}: min at {zmin:.1f}°")
    # The quantity the system estimates: the two-camera cloud base, across the baseline.
    from allsky_core.uncertainty import planning as pl

    spec = pl.PlanSpec("equidistant", 190.0, 1024, 0.5, 1.0, 0.5, 1500.0, 1500.0, 80.0)
    zen = np.linspace(0.0, 80.0, 81)
    pts = np.stack([np.full_like(zen, 500.0), 1500.0 * np.tan(np.radians(zen)), np.full_like(zen, 1500.0)], axis=-1)
    rel = pl.predict_points(spec, 1000.0, pts).sigma[:, 2] / 1500.0
    minima["two-camera cloud base (1 km baseline)"] = float(zen[np.argmin(rel)])
    ax.plot(zen, rel / rel.min(), "k:", lw=2,
            label=f"two-camera cloud base σ/base (b 1 km, 0.5 px, 1°/0.5°): min at {zen[np.argmin(rel)]:.0f}°")
    y = th.relative_sigma_r(phi, sigma_zenith_rad=one, normalise="slant")
    minima["σφ = 1°, σr / slant range"] = th.zenith_of_minimum_relative_sigma(sigma_zenith_rad=one, normalise="slant")
    ax.plot(np.degrees(phi), y / y.min(), "k--", label=f"σφ = 1°, σr / slant range: min at {minima['σφ = 1°, σr / slant range']:.1f}°")
    ax.axvline(45.0, color="0.6", lw=0.8)
    ax.set_yscale("log")
    ax.set_ylim(0.9, 30)
    ax.set_xlabel("zenith angle φ [deg]")
    ax.set_ylabel("σr / r, normalised to its minimum [-]")
    ax.set_title("Is the relative uncertainty lowest at 45°? (full Jacobian)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6.5)
    fig.tight_layout()
    fig.savefig(out / "relative_uncertainty_minimum.png")
    plt.close(fig)
    return minima


def resolution_crossing():
    """Zenith angle where the characteristic resolution res/r exceeds the total σr/r (thesis: 65-75°)."""
    kw = dict(sigma_altitude_m=100.0, sigma_theta_rad=math.radians(1.0), sigma_zenith_rad=math.radians(1.0))
    out = {}
    for n in N_PIXELS:
        incl, res = th.pixel_footprint(FOV_DEG, n, Z_M, 89.5)
        p = np.radians(incl)
        r = Z_M * np.tan(p)
        for label, total in (("thesis θ=45°", th.sensitivity_terms_thesis(Z_M, p, math.radians(45), **kw)["total"]),
                             ("full", th.sensitivity_terms_full(Z_M, p, **kw)["total"])):
            above = np.flatnonzero(res / r > total / r)
            out[(n, label)] = float(incl[above[0]]) if above.size else float("nan")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="renders/studies/uncertainty")
    a = ap.parse_args(argv)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    fig_1_10(out)
    fig_1_11(out)
    fig_1_12(out)
    ratios = fig_thesis_vs_full(out)
    minima = fig_minimum(out)
    print("pixel footprint at zenith (res/z), FOV 190:")
    for n in N_PIXELS:
        incl, res = th.pixel_footprint(FOV_DEG, n)
        i60 = np.searchsorted(incl, 60.0)
        i80 = np.searchsorted(incl, 80.0)
        print(f"  N={n:5d}: zenith {res[0]:.5f}, 60 deg {res[i60]:.5f}, 80 deg {res[i80]:.5f}")
    print("sigma_r thesis / full over azimuth (min, max):")
    for zen, (lo, hi) in ratios.items():
        print(f"  zenith {zen:4.0f} deg: {lo:.3f} .. {hi:.3f}")
    print("zenith angle of the minimum of sigma_r / r:")
    for k, v in minima.items():
        print(f"  {k:40s} {v:6.2f} deg")
    print("zenith angle where the pixel footprint exceeds σr (σz 100 m, σθ = σφ = 1°, z 1000 m):")
    for (n, label), v in resolution_crossing().items():
        print(f"  N={n:5d} {label:13s} " + (f"{v:6.2f} deg" if np.isfinite(v) else "not up to 89.5 deg (Δφ_pix < σφ)"))
    for p in sorted(out.glob("*.png")):
        print(f"wrote {p} ({p.stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    main()
