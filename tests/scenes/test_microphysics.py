"""Microphysical cloud optics: adiabatic liquid water, droplet sizes, extinction, the Mie phase function.

Reference values are computed by hand from the formulas the module cites (tolerances chosen
before running): Γ_ad ≈ 2 g m⁻³ km⁻¹ near 285 K, 850 hPa; r_eff = (3 LWC / (4 π ρ_w k N))^(1/3);
β = 3 LWC / (2 ρ_w r_eff); the size-averaged Mie asymmetry of 10 µm droplets at 550 nm ≈ 0.86
(Hansen and Travis 1974).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from synth import microphysics as mp
from synth.scene import SceneError, load_scene, read_scene_dict


def test_adiabatic_lapse_of_liquid_water():
    g = mp.adiabatic_lwc_lapse(285.0, 85000.0) * 1e6  # g/m^3 per km
    assert 1.8 < g < 2.3
    # warmer bases condense more water per metre of ascent
    assert mp.adiabatic_lwc_lapse(295.0, 95000.0) > mp.adiabatic_lwc_lapse(275.0, 75000.0)
    t, p = mp.isa_temperature_pressure(1200.0)
    assert t == pytest.approx(288.15 - 7.8) and 87000 < p < 89000
    assert 1.5 < mp.lwc_lapse_kg_m3_per_m(load_scene(_scene()).render.microphysics_spec, 1200.0) * 1e6 < 2.5


def test_effective_radius_and_extinction_by_hand():
    lwc = 1e-3  # 1 g/m^3
    n = 100e6  # 100 /cm^3
    r = float(mp.effective_radius_m(lwc, n, 0.8))
    assert r == pytest.approx((3 * 1e-3 / (4 * math.pi * 1000 * 0.8 * 1e8)) ** (1 / 3))
    assert 14e-6 < r < 15e-6
    b = float(mp.extinction_per_m(lwc, r))
    assert b == pytest.approx(1.5e-3 / (1000 * r))
    assert 0.09 < b < 0.12  # ~100 /km
    assert float(mp.extinction_per_m(0.0, 0.0)) == 0.0
    # more droplets of the same water: smaller and more of them, more extinction (N^(1/3))
    assert float(mp.extinction_per_m(lwc, mp.effective_radius_m(lwc, 8 * n))) == pytest.approx(2 * b)


def _scene(**micro):
    d, _ = read_scene_dict("test_pair")
    d = copy.deepcopy(d)
    d["render"].update(representation="volume", cloud_optics="microphysical")
    if micro:
        d["render"]["microphysics"] = micro
    return d


def _geom(base=1200.0, top=1900.0):
    from synth.clouds import cumulus_mesh

    return cumulus_mesh((0.0, 0.0), base, top, 800.0, seed=1, cloud_id=1)


def test_lwc_grows_above_the_base_and_extinction_is_cumulus_like():
    spec = load_scene(_scene()).render.microphysics_spec
    g = _geom()
    lwc, bmin, bmax = mp.lwc_grid(g, spec, 1200.0, resolution=32)
    assert lwc.min() >= 0.0
    nz = lwc.shape[0]
    zc = bmin[2] + (np.arange(nz) + 0.5) / nz * (bmax[2] - bmin[2])
    core = lwc[:, 12:20, 12:20].mean(axis=(1, 2))
    inside = core > 0
    # adiabatic growth: the core's mean LWC rises with height over the lower half of the cloud
    lower = inside & (zc < 1200 + 350)
    assert np.corrcoef(zc[lower], core[lower])[0, 1] > 0.9
    # never above the adiabatic value f_ad Γ_ad h times the largest turbulent factor
    ad = spec.adiabatic_fraction * mp.lwc_lapse_kg_m3_per_m(spec, 1200.0) * (zc - 1200.0)
    assert np.all(lwc.max(axis=(1, 2)) <= ad * 5 + 1e-12)
    beta = mp.extinction_grid(lwc, spec)
    peak_per_km = float(beta.max()) * 1000
    assert 40 < peak_per_km < 400  # tens to a few hundred per km in the core
    assert np.percentile(beta[beta > 0], 50) * 1000 > 5


def test_turbulent_factor_has_mean_one():
    f = mp.turbulent_factor((24, 24, 24), 5, 0.4)
    assert f.mean() == pytest.approx(1.0, abs=0.05)
    assert 0.25 < np.std(np.log(f)) < 0.55
    assert np.all(mp.turbulent_factor((4, 4, 4), 5, 0.0) == 1.0)


def test_committed_mie_table():
    t = mp.mie_table()
    mu, p = t["mu"], t["phase"]
    assert 2 * math.pi * np.trapezoid(p, mu) == pytest.approx(1.0, rel=1e-6)
    assert 0.84 < t["g"] < 0.88 and t["g_table"] == pytest.approx(t["g"], abs=0.005)
    assert np.all(t["albedo"] > 0.9999) and np.all(t["albedo"] <= 1.0)
    assert t["albedo"][0] < t["albedo"][1] < t["albedo"][2]  # water absorbs more in the red
    assert np.all((t["qext"] > 1.95) & (t["qext"] < 2.2))
    deg = np.degrees(np.arccos(mu))
    side = np.interp(90.0, deg[::-1], p[::-1])
    assert p[-1] > 1e4 * side  # the diffraction peak
    bow = (deg > 130) & (deg < 150)
    assert 135 < deg[bow][np.argmax(p[bow])] < 145  # the cloudbow
    assert p[bow].max() > 3 * side


def test_mie_table_recomputes_close_to_the_committed_one():
    pytest.importorskip("miepython")
    t = mp.make_mie_table(n_mu=2049, n_radii=6, n_angles=600, path=None)
    c = mp.mie_table()
    assert t["g"] == pytest.approx(c["g"], abs=0.01)
    assert t["energy_check"] == pytest.approx(1.0, abs=0.01)


def test_double_hg_fit_keeps_the_asymmetry():
    w, g1, g2 = mp.double_hg_params()
    g = mp.mie_table()["g"]
    assert w * g1 + (1 - w) * g2 == pytest.approx(g, abs=1e-6)
    assert 0.85 < w < 1 and g1 > g and g2 < 0


def _mean_cosine(phase_dict, n=40000):
    from synth.backend import init_mitsuba

    mi = init_mitsuba()
    import drjit as dr

    p = mi.load_dict(phase_dict)
    it = dr.zeros(mi.MediumInteraction3f, n)
    it.wi = mi.Vector3f(0, 0, 1)
    it.sh_frame = mi.Frame3f(it.wi)
    rng = mi.PCG32(n)
    wo, _, _ = p.sample(mi.PhaseFunctionContext(None), it, rng.next_float32(),
                        mi.Point2f(rng.next_float32(), rng.next_float32()))
    return -float(np.mean(np.array(wo.z)))  # forward = -wi


@pytest.mark.parametrize("kind", ["mie", "double_hg"])
def test_mitsuba_phase_functions_scatter_forward_with_the_tables_asymmetry(kind):
    d, f = mp.phase_dict(kind, table_size=8193)
    assert f == 1.0
    # 40000 samples: the mean cosine's standard error is ~0.002
    assert _mean_cosine(d) == pytest.approx(mp.mie_table()["g"], abs=0.015)


def test_similarity_keeps_the_transport_coefficient():
    from synth.render import medium_optics

    g = mp.mie_table()["g"]
    o = medium_optics(load_scene(_scene(similarity_g=0.5)))
    assert o["phase"] == {"type": "hg", "g": 0.5}
    omega = np.asarray(mp.rgb_albedo())
    # sigma_s' (1 - g') = sigma_s (1 - g) per unit of the grid's extinction (green channel scales the grid)
    assert o["scale"] * o["albedo"][1] * 0.5 == pytest.approx(omega[1] * (1 - g), rel=1e-6)
    full = medium_optics(load_scene(_scene()))
    assert full["scale"] == 1.0 and full["phase"]["type"] == "tabphase" and full["albedo"] == pytest.approx(omega)


def test_bad_microphysics_fields_are_named():
    with pytest.raises(SceneError, match="microphysics.droplet_number_per_cm3"):
        load_scene(_scene(droplet_number_per_cm3=-5))
    with pytest.raises(SceneError, match="microphysics.phase"):
        load_scene(_scene(phase="rayleigh"))
    d = _scene()
    d["render"]["cloud_optics"] = "exact"
    with pytest.raises(SceneError, match="cloud_optics"):
        load_scene(d)


def test_default_scene_dump_has_no_new_keys():
    """Scenes that do not ask for the new optics dump as before (fingerprints and references unchanged)."""
    s = load_scene("test_pair")
    r = s.to_dict()["render"]
    assert "cloud_optics" not in r and "microphysics" not in r


def test_tiny_microphysical_render_keeps_the_truth(tmp_path):
    from allsky_core.io import read_exr
    from synth.render import render_scene

    d = _scene(table_size=4097)  # a shorter table: quicker to load, the same optics to 1e-3 in g
    d["render"]["max_depth"] = 32
    d.setdefault("sky", {})["sun_scale"] = 0.0  # no many-sample sun window: the sky lights the clouds
    a = render_scene(d, tmp_path / "m", size=32, spp=2, stations="A", progress=False)
    d2 = copy.deepcopy(d)
    del d2["render"]["cloud_optics"]
    b = render_scene(d2, tmp_path / "b", size=32, spp=2, stations="A", progress=False)
    ta, tb = np.load(a / "A" / "truth" / "frame_000.npz"), np.load(b / "A" / "truth" / "frame_000.npz")
    assert np.array_equal(ta["cloud_id"], tb["cloud_id"])  # the optics move no truth
    assert (ta["cloud_id"] > 0).any()
    ra = read_exr(a / "A" / "frame_000.exr")
    assert np.all(np.isfinite(ra)) and ra.max() > 0
    assert "microphysical" in (a / "scene.toml").read_text()


def test_peak_truncation_keeps_the_side_and_back_and_reports_the_cut():
    t = mp.mie_table()
    mu, p = t["mu"], t["phase"]
    q, f = mp.truncate_peak(mu, p, 10.0)
    assert 2 * math.pi * np.trapezoid(q, mu) == pytest.approx(1.0, rel=1e-6)
    assert 0.3 < f < 0.7  # about half of a droplet's scattering is the diffraction peak
    out = mu < math.cos(math.radians(10.0))
    assert np.allclose(q[out], p[out] / (1 - f), rtol=1e-3)  # away from the peak: the shape kept
    d, scale = mp.phase_dict("mie", peak_truncation_deg=10.0, table_size=2049)
    assert d["type"] == "tabphase" and scale == pytest.approx(1 - f, rel=1e-6)
    from synth.render import medium_optics

    o = medium_optics(load_scene(_scene(peak_truncation_deg=10.0)))
    omega = np.asarray(mp.rgb_albedo())
    # scattering scaled by (1 - f), absorption kept
    assert o["scale"] * o["albedo"][1] == pytest.approx((1 - f) * omega[1], rel=1e-6)
    assert o["scale"] * (1 - o["albedo"][1]) == pytest.approx(1 - omega[1], rel=1e-3)


def test_builtin_microphysical_scene():
    s = load_scene("microphysical")
    assert s.render.optics == "microphysical" and s.render.denoise
    assert s.render.microphysics_spec.peak_truncation_deg == 10.0
    assert s.render.max_depth >= 64  # bench_cloud_optics: the full orders need 64
