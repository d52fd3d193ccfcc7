"""Cloud optics from microphysics: liquid water, droplet sizes, extinction and the Mie phase function.

A cumulus is a parcel of air lifted past its condensation level. Above the base its liquid
water content (LWC) grows about linearly with height, at the adiabatic rate Γ_ad (about
2 g m⁻³ per km for a base near 285 K and 850 hPa), reduced by entrainment of dry air to a
fraction ``f_ad`` of it (sub-adiabatic factor, 0.3-0.9 in observed cumulus; Brenguier et al.
2000, J. Atmos. Sci. 57, 803). Turbulence makes the LWC vary inside the cloud; we multiply
the adiabatic profile by a log-normal fractal field (``synth.clouds.fractal_noise``) of mean 1
and by the cloud's soft edge, where mixing with clear air dilutes it.

With a droplet number concentration N (50-100 cm⁻³ maritime, 200-1000 continental) and
the ratio k = r_v³ / r_eff³ of the size distribution (0.8 maritime, 0.67 continental;
Martin, Johnson and Spice 1994, J. Atmos. Sci. 51, 1823), the effective radius is

    r_eff = (3 LWC / (4 π ρ_w k N))^(1/3)

and, in the geometric-optics limit (extinction efficiency 2), the extinction coefficient is

    β = 3 LWC / (2 ρ_w r_eff)

(Stephens 1978, J. Atmos. Sci. 35, 2123): tens of km⁻¹ in thin parts, ~100 km⁻¹ in cores.

The phase function is Mie theory (``miepython``, Prahl) for liquid water spheres averaged
over a gamma size distribution of effective radius ``MIE_REFF_UM`` and effective variance
``MIE_VEFF`` (Hansen and Travis 1974, Space Sci. Rev. 16, 527) at 550 nm, tabulated on a
uniform grid of the scattering angle's cosine for Mitsuba's ``tabphase`` (whose last value is
forward scattering). The table is computed once and committed (``synth/data/mie_phase.npz``,
by :func:`make_mie_table`): Mie sums for size parameters up to ~500 take minutes. The
alternative is a double Henyey-Greenstein fit to the same table (Mitsuba ``blendphase``).

Single-scattering albedo: from the same Mie sums at 450, 550 and 650 nm with the refractive
index of water (Hale and Querry 1973, Appl. Opt. 12, 555), 1 - ω₀ ~ 1e-6-1e-5: clouds are
conservative scatterers in the visible.
"""

from __future__ import annotations

import functools
import math
import pathlib

import numpy as np

from allsky_core.errors import InputError

#: Density of liquid water [kg/m^3].
RHO_W = 1000.0
#: Specific heat of dry air at constant pressure [J/(kg K)].
CP = 1004.0
#: Gas constants of dry air and water vapour [J/(kg K)].
RD, RV = 287.04, 461.5
#: Latent heat of vaporisation [J/kg].
LV = 2.5e6
#: Gravity [m/s^2].
G0 = 9.80665

#: Wavelengths of the RGB channels [µm] and water's refractive index there (Hale and Querry 1973).
WAVELENGTHS_UM = (0.65, 0.55, 0.45)
WATER_INDEX = (1.3311 + 1.64e-8j, 1.3330 + 1.96e-9j, 1.3374 + 8.49e-10j)

#: Size distribution of the tabulated phase function: gamma distribution, effective radius [µm]
#: and effective variance [-] (Hansen and Travis 1974; 0.1 is typical of cumulus).
MIE_REFF_UM = 10.0
MIE_VEFF = 0.1

#: The committed Mie table.
MIE_TABLE_PATH = pathlib.Path(__file__).resolve().parent / "data" / "mie_phase.npz"


class MicrophysicsError(InputError):
    """Microphysical cloud optics cannot be built as asked."""


# -- thermodynamics -----------------------------------------------------------------------


def isa_temperature_pressure(z_m: float) -> tuple[float, float]:
    """International Standard Atmosphere temperature [K] and pressure [Pa] at altitude ``z_m`` (troposphere)."""
    t = 288.15 - 0.0065 * z_m
    p = 101325.0 * (t / 288.15) ** (G0 / (RD * 0.0065))
    return t, p


def saturation_vapour_pressure(t_k: float) -> float:
    """Saturation vapour pressure over water [Pa] (Bolton 1980, Mon. Wea. Rev. 108, 1046)."""
    tc = t_k - 273.15
    return 611.2 * math.exp(17.67 * tc / (tc + 243.5))


def adiabatic_lwc_lapse(t_k: float, p_pa: float) -> float:
    """Adiabatic rate of increase of liquid water content with height [kg m⁻³ per m].

    Γ_ad = ρ_air c_p (Γ_d - Γ_s) / L_v, with Γ_s the saturated (pseudo-)adiabatic lapse rate at
    ``t_k``, ``p_pa`` (e.g. Albrecht et al. 1990, J. Atmos. Sci. 47, 1785): 2.0e-6 at 285 K,
    850 hPa (2 g m⁻³ per km).
    """
    es = saturation_vapour_pressure(t_k)
    rs = RD / RV * es / (p_pa - es)
    gamma_d = G0 / CP
    gamma_s = gamma_d * (1 + LV * rs / (RD * t_k)) / (1 + LV**2 * rs * RD / (RV * CP * RD * t_k**2))
    rho = p_pa / (RD * t_k * (1 + 0.61 * rs))
    return float(rho * CP * (gamma_d - gamma_s) / LV)


# -- droplet optics -------------------------------------------------------------------------


def effective_radius_m(lwc_kg_m3, number_per_m3: float, k: float = 0.8):
    """Effective radius r_eff = (3 LWC / (4 π ρ_w k N))^(1/3) [m] (zero where LWC is zero)."""
    lwc = np.maximum(np.asarray(lwc_kg_m3, float), 0.0)
    return np.cbrt(3.0 * lwc / (4.0 * math.pi * RHO_W * k * number_per_m3))


def extinction_per_m(lwc_kg_m3, reff_m):
    """Extinction coefficient β = 3 LWC / (2 ρ_w r_eff) [1/m] (zero where LWC or r_eff is zero)."""
    lwc = np.maximum(np.asarray(lwc_kg_m3, float), 0.0)
    r = np.asarray(reff_m, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        b = np.where((r > 0) & (lwc > 0), 1.5 * lwc / (RHO_W * np.where(r > 0, r, 1.0)), 0.0)
    return b


def gamma_size_distribution(r_um, reff_um: float, veff: float):
    """Number density of a gamma size distribution n(r) ∝ r^((1-3v)/v) exp(-r/(r_eff v)) [relative]."""
    r = np.asarray(r_um, float)
    a = (1.0 - 3.0 * veff) / veff
    logn = a * np.log(r) - r / (reff_um * veff)
    return np.exp(logn - logn.max())


def make_mie_table(n_mu: int = 32769, reff_um: float = MIE_REFF_UM, veff: float = MIE_VEFF,
                   n_radii: int = 48, n_angles: int = 4000, path: pathlib.Path | None = MIE_TABLE_PATH) -> dict:
    """Compute (and optionally save) the size-averaged Mie phase function and optical properties.

    The Mie intensities are summed over ``n_radii`` radii of the gamma distribution on a
    scattering-angle grid θ = π s² (``n_angles`` points: dense in the diffraction peak), and
    turned into cell averages over a uniform grid of ``n_mu`` cosines (the energy of each cell
    kept, the diffraction peak spread over the last ~0.6°), the form ``tabphase`` interpolates.

    Returns a dict: ``mu`` (n_mu,) cosines from -1 to 1, ``phase`` (n_mu,) the phase function
    at 550 nm with ∫ p dΩ = 1 [1/sr], ``g`` the asymmetry from the Mie coefficients and
    ``g_table`` that of the table [-], ``albedo`` (3,) and ``qext`` (3,) the single-scattering
    albedos and extinction efficiencies at ``WAVELENGTHS_UM`` [-], ``reff_um``, ``veff``.
    Needs ``miepython`` (slow without its JIT: set ``MIEPYTHON_USE_JIT=1``).
    """
    import miepython  # noqa: PLC0415

    s = np.linspace(0.0, 1.0, int(n_angles))
    theta = math.pi * s**2
    cth = np.cos(theta)
    r = np.linspace(max(0.5, reff_um * (1 - 4 * math.sqrt(veff))), reff_um * (1 + 6 * math.sqrt(veff)), n_radii)
    w = gamma_size_distribution(r, reff_um, veff) * (r[1] - r[0])
    geo = math.pi * r**2 * w  # cross-section weights [µm^2]
    albedo, qext = [], []
    acc = np.zeros_like(theta)
    g_num = 0.0
    csca550 = 0.0
    for lam, m in zip(WAVELENGTHS_UM, WATER_INDEX):
        csca = cext = 0.0
        for ri, gi in zip(r, geo):
            x = 2 * math.pi * ri / lam
            qe, qs, _, gg = miepython.efficiencies_mx(m, x)
            cext += gi * float(qe)
            csca += gi * float(qs)
            if lam == 0.55:
                g_num += gi * float(qs) * float(gg)
                acc += gi * np.asarray(miepython.i_unpolarized(m, x, cth, norm="qsca"))
        albedo.append(csca / cext)
        qext.append(cext / float(np.sum(geo)))
        if lam == 0.55:
            csca550 = csca
    p_theta = acc / csca550
    # cumulative energy from the back (mu = -1) to the front (mu = +1): ∫ p 2π sinθ dθ
    dens = p_theta * 2 * math.pi * np.sin(theta)
    cum_from_front = np.concatenate([[0.0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(theta))])
    total = cum_from_front[-1]
    mu_grid = np.linspace(-1.0, 1.0, int(n_mu))
    edges = np.clip(np.concatenate([[-1.0], 0.5 * (mu_grid[1:] + mu_grid[:-1]), [1.0]]), -1, 1)
    # energy beyond cosine c (towards the front) is cum_from_front at θ = arccos(c)
    e = np.interp(np.arccos(edges), theta, cum_from_front)
    phase = (e[:-1] - e[1:]) / (2 * math.pi * np.diff(edges))
    phase = phase / total
    # tabphase interpolates linearly between the values: normalise that representation
    phase = phase / (2 * math.pi * np.trapezoid(phase, mu_grid))
    out = {"mu": mu_grid, "phase": phase, "g": g_num / csca550,
           "g_table": float(2 * math.pi * np.trapezoid(phase * mu_grid, mu_grid)),
           "albedo": np.asarray(albedo), "qext": np.asarray(qext),
           "reff_um": float(reff_um), "veff": float(veff), "energy_check": float(total)}
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **out)
    return out


@functools.lru_cache(maxsize=1)
def mie_table() -> dict:
    """The committed size-averaged Mie table (:func:`make_mie_table`)."""
    if not MIE_TABLE_PATH.exists():
        raise MicrophysicsError(f"{MIE_TABLE_PATH}: Mie phase table missing; run "
                                "'MIEPYTHON_USE_JIT=1 python -m synth.microphysics' to compute it")
    with np.load(MIE_TABLE_PATH) as z:
        return {k: (z[k] if z[k].ndim else z[k].item()) for k in z.files}


def hg(mu, g: float):
    """Henyey-Greenstein phase function [1/sr] at scattering cosines ``mu``."""
    mu = np.asarray(mu, float)
    return (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * mu) ** 1.5)


def fit_double_hg(mu, phase) -> tuple[float, float, float]:
    """Double Henyey-Greenstein w HG(g1) + (1-w) HG(g2) fitted to a phase function.

    Least squares on log p over the scattering angle (so the forward peak and the side and
    back directions weigh alike), with the asymmetry w g1 + (1-w) g2 held to the table's.
    Returns (w, g1, g2).
    """
    from scipy.optimize import least_squares  # noqa: PLC0415

    mu = np.asarray(mu, float)
    # sample uniformly in angle, not in cosine
    th = np.linspace(0.0, math.pi, 721)
    pm = np.interp(np.cos(th), mu, phase)
    g0 = float(2 * math.pi * np.trapezoid(phase * mu, mu))

    def model(x):
        w, g1 = x
        g2 = (g0 - w * g1) / (1 - w)
        return w * hg(np.cos(th), g1) + (1 - w) * hg(np.cos(th), g2), g2

    def resid(x):
        m, g2 = model(x)
        pen = 0.0 if -0.99 < g2 < 0.99 else 100.0
        return np.log(m) - np.log(pm) + pen

    sol = least_squares(resid, x0=[0.9, 0.9], bounds=([0.5, 0.5], [0.9999, 0.995]))
    w, g1 = sol.x
    return float(w), float(g1), float((g0 - w * g1) / (1 - w))


# -- the cloud's liquid water ------------------------------------------------------------------


def lwc_lapse_kg_m3_per_m(spec, base_altitude_m: float) -> float:
    """Adiabatic LWC lapse at a cloud's base [kg m⁻³ per m]: the spec's, or from the ISA at the base."""
    if getattr(spec, "lwc_lapse_g_m3_per_km", None) is not None:
        return float(spec.lwc_lapse_g_m3_per_km) * 1e-6
    t, p = isa_temperature_pressure(base_altitude_m)
    return adiabatic_lwc_lapse(t, p)


def turbulent_factor(shape, seed: int, sigma: float) -> np.ndarray:
    """Log-normal multiplicative field of mean 1 from fractal noise: exp(σ z - σ²/2), z standardised [-]."""
    from synth.clouds import fractal_noise  # noqa: PLC0415

    if sigma <= 0:
        return np.ones(shape)
    n = fractal_noise(shape, seed)
    z = (n - n.mean()) / max(float(n.std()), 1e-12)
    return np.exp(sigma * z - 0.5 * sigma * sigma)


def lwc_grid(geom, spec, base_altitude_m: float, resolution: int = 64, seed: int | None = None):
    """Liquid water content [kg/m^3] of a cumulus on the grid of :func:`synth.clouds.density_grid`.

    LWC = f_ad Γ_ad (z - z_base) x edge x turbulence: adiabatic growth above the base
    (``base_altitude_m`` above sea level sets Γ_ad through the ISA unless the spec gives it),
    the soft edge of the cloud's distance field (:data:`synth.clouds.EDGE_SOFTNESS`), and
    :func:`turbulent_factor`. Returns (lwc (Z, Y, X) float64, bbox_min, bbox_max).
    """
    from synth.clouds import cloud_grid  # noqa: PLC0415

    Z, p, edge, bmin, bmax = cloud_grid(geom, resolution)
    nz, ny, nx = Z.shape
    height = np.maximum(Z - geom.base_z_m, 0.0)
    turb = turbulent_factor((nz, ny, nx), seed if seed is not None else geom.id * 7919 + 13, spec.turbulence)
    lwc = spec.adiabatic_fraction * lwc_lapse_kg_m3_per_m(spec, base_altitude_m) * height * edge * turb
    lwc[p[..., 2] < 0.0] = 0.0
    return lwc, bmin, bmax


def extinction_grid(lwc, spec, reff_m=None) -> np.ndarray:
    """Extinction [1/m] of an LWC grid, with r_eff given or from N and k (:func:`effective_radius_m`)."""
    if reff_m is None:
        reff_m = effective_radius_m(lwc, spec.droplet_number_per_cm3 * 1e6, spec.dispersion_k)
    return extinction_per_m(lwc, reff_m).astype(np.float32)


# -- Mitsuba phase functions --------------------------------------------------------------------


def truncate_peak(mu, phase, angle_deg: float) -> tuple[np.ndarray, float]:
    """The phase function with its forward peak cut at ``angle_deg`` and the fraction f cut.

    Delta-truncation (Potter 1970, J. Atmos. Sci. 27, 617; the idea of delta-M, Wiscombe 1977):
    within ``angle_deg`` of the forward direction the phase function is flattened to its value
    there, the energy removed (f, about half of a droplet's scattering: the diffraction peak) is
    treated as not scattered at all, and the rest renormalised: p' = p_flat / (1 - f), σ_s' =
    (1 - f) σ_s. Radiances away from the forward direction keep; light scattered by less than
    ``angle_deg`` goes on unscattered. NEE towards the sun through the peak (values of ~500 / sr)
    makes most of a droplet-cloud render's Monte Carlo noise; the truncation removes it.
    """
    mu = np.asarray(mu, float)
    p = np.asarray(phase, float).copy()
    mc = math.cos(math.radians(angle_deg))
    pc = float(np.interp(mc, mu, p))
    cut = mu > mc
    removed = np.where(cut, p - pc, 0.0)
    f = float(2 * math.pi * np.trapezoid(np.maximum(removed, 0.0), mu))
    p[cut] = np.minimum(p[cut], pc)
    p = p / (2 * math.pi * np.trapezoid(p, mu))
    return p, f


def phase_dict(kind: str, similarity_g: float | None = None, table_size: int | None = None,
               peak_truncation_deg: float | None = None) -> tuple[dict, float]:
    """Mitsuba phase function of cloud droplets and the factor on the scattering coefficient.

    ``kind``: ``"mie"`` (``tabphase`` of the committed table, resampled to ``table_size``
    cosines when given) or ``"double_hg"`` (``blendphase`` of the :func:`fit_double_hg` fit).
    With ``similarity_g`` below the table's asymmetry g, the phase function is replaced by
    HG(similarity_g) and the scattering coefficient scaled by (1 - g) / (1 - similarity_g)
    (first-order similarity): diffuse reflection and transmission keep to first order, but the
    diffraction peak, the cloudbow and the glory are gone; near the sun and at cloud edges seen
    against it the radiance is then not that of droplets.
    """
    t = mie_table()
    g = float(t["g"])
    if similarity_g is not None and similarity_g < g:
        return {"type": "hg", "g": float(similarity_g)}, (1.0 - g) / (1.0 - float(similarity_g))
    if kind == "mie":
        mu, p = t["mu"], t["phase"]
        f = 0.0
        if peak_truncation_deg is not None and peak_truncation_deg > 0:
            p, f = truncate_peak(mu, p, peak_truncation_deg)
        if table_size is not None and table_size != len(mu):
            m2 = np.linspace(-1, 1, int(table_size))
            p = np.interp(m2, mu, p)
        return {"type": "tabphase", "values": ", ".join(f"{v:.7g}" for v in p)}, 1.0 - f
    if kind == "double_hg":
        w, g1, g2 = double_hg_params()
        # blendphase: weight is that of phase2
        return {"type": "blendphase", "weight": 1.0 - w,
                "phase1": {"type": "hg", "g": g1}, "phase2": {"type": "hg", "g": g2}}, 1.0
    raise MicrophysicsError(f"phase: unknown kind {kind!r}; expected 'mie' or 'double_hg'")


@functools.lru_cache(maxsize=1)
def double_hg_params() -> tuple[float, float, float]:
    """(w, g1, g2) of the double-HG fit to the committed Mie table."""
    t = mie_table()
    return fit_double_hg(t["mu"], t["phase"])


def rgb_albedo() -> list[float]:
    """Single-scattering albedo per RGB channel from the committed Mie table [-]."""
    return [float(a) for a in mie_table()["albedo"]]


if __name__ == "__main__":  # pragma: no cover - one-off table generation
    out = make_mie_table()
    print(f"wrote {MIE_TABLE_PATH}: g = {out['g']:.4f}, albedo = {out['albedo']}, qext = {out['qext']}")
