"""Thesis section 1.4 (eq. 1.21-1.33) and the full-Jacobian versions.

Expected values are derived by hand from the equations quoted in each test.
"""

import math

import numpy as np
import pytest

from allsky_core.errors import BelowHorizonError, InputError
from allsky_core.uncertainty import numerical_jacobian
from allsky_core.uncertainty import thesis as th

DEG = math.pi / 180


def test_angular_resolution_eq_1_21():
    assert th.angular_resolution_deg(190.0, 1260) == pytest.approx(190.0 / 1260)
    with pytest.raises(InputError, match="n_px"):
        th.angular_resolution_deg(190.0, 0)
    with pytest.raises(InputError, match="fov_deg"):
        th.angular_resolution_deg(-5.0, 100)


def test_pixel_footprint_eq_1_22_telescopes():
    incl, res = th.pixel_footprint(190.0, 640, altitude_m=1000.0, max_zenith_deg=80.0)
    d = 190.0 / 640
    assert res[0] == pytest.approx(1000.0 * math.tan(d * DEG))
    # The sum of footprints is O_n = z tan(n Δφ).
    assert res.sum() == pytest.approx(1000.0 * math.tan(incl[-1] * DEG))
    assert np.all(np.diff(res) > 0)  # grows towards the horizon
    with pytest.raises(InputError, match="altitude_m"):
        th.pixel_footprint(190.0, 640, altitude_m=0.0)
    with pytest.raises(BelowHorizonError, match="max_zenith_deg"):
        th.pixel_footprint(190.0, 640, max_zenith_deg=95.0)


def test_eq_1_28_equals_eq_1_29():
    rng = np.random.default_rng(1)
    z, p, t = 1000.0, rng.uniform(0.05, 1.4, 50), rng.uniform(0, 2 * np.pi, 50)
    a = th.sigma_r_thesis(z, p, t, 100.0, 1 * DEG, 1 * DEG)
    b = th.sigma_r_thesis_expanded(z, p, t, 100.0, 1 * DEG, 1 * DEG)
    np.testing.assert_allclose(a, b, rtol=1e-12)


def test_sigma_xy_eq_1_27_matches_finite_differences():
    z, p, t = 1500.0, 0.7, 0.4
    f = lambda v: np.array([v[0] * math.cos(v[1]) * math.tan(v[2]), v[0] * math.sin(v[1]) * math.tan(v[2])])
    j = numerical_jacobian(f, [z, t, p])
    s = np.array([50.0, 2 * DEG, 1 * DEG])
    sx, sy = th.sigma_xy_thesis(z, p, t, *s)
    np.testing.assert_allclose([sx, sy], np.sqrt(((j * s) ** 2).sum(axis=1)), rtol=1e-7)


def test_full_jacobian_removes_azimuth():
    """r = z tan φ: σr² = tan²φ σz² + z² sec⁴φ σφ², for every azimuth, also from the 2x2 (x, y) covariance."""
    z, p = 1000.0, 50 * DEG
    cov = np.diag([100.0**2, (1 * DEG) ** 2, (1 * DEG) ** 2])
    expect = math.sqrt((math.tan(p) * 100) ** 2 + (z / math.cos(p) ** 2 * DEG) ** 2)
    assert th.sigma_r_full(z, p, 100.0, DEG) == pytest.approx(expect)
    for t in np.linspace(0, 2 * np.pi, 9):
        cxy, sr, _ = th.position_covariance_full(z, p, t, cov)
        assert sr == pytest.approx(expect, rel=1e-10)
    terms = th.sensitivity_terms_full(z, p, 100.0, DEG, DEG)
    assert terms["azimuth"] == 0.0
    assert terms["total"] == pytest.approx(expect)


def test_thesis_vs_full_at_45_deg_azimuth():
    """At θ = 45° with σθ = 0 the thesis's cos⁴θ + sin⁴θ = 1/2 factor gives σr / sqrt(2)."""
    z, p = 1000.0, 30 * DEG
    full = th.sigma_r_full(z, p, 100.0, DEG)
    thesis = th.sigma_r_thesis(z, p, 45 * DEG, 100.0, 0.0, DEG)
    assert thesis == pytest.approx(full / math.sqrt(2))
    # ... and at θ = 0 the two agree.
    assert th.sigma_r_thesis(z, p, 0.0, 100.0, 0.0, DEG) == pytest.approx(full)


def test_characteristic_eq_1_33():
    s, r = th.characteristic(10.0, 2000.0, 1000.0)
    assert (s, r) == pytest.approx((0.005, 2.0))


@pytest.mark.parametrize(
    "projection, expected_deg",
    [
        ("equidistant", 45.0),  # σφ constant: maximise sin 2φ
        # equisolid σφ ∝ 1/cos(φ/2): tan(φ/2) tan(2φ) = 4
        ("equisolid", None),
        # orthographic σφ ∝ 1/cos φ: maximise cos φ sin 2φ -> tan²φ = 1/2
        ("orthographic", math.degrees(math.atan(math.sqrt(0.5)))),
    ],
)
def test_minimum_of_relative_uncertainty(projection, expected_deg):
    f = lambda p: th.sigma_zenith_from_pixel(projection, p, 300.0, 0.5)
    got = th.zenith_of_minimum_relative_sigma(sigma_zenith_rad=f)
    if expected_deg is None:
        p = math.radians(got)
        assert math.tan(p / 2) * math.tan(2 * p) == pytest.approx(4.0, rel=1e-4)
    else:
        assert got == pytest.approx(expected_deg, abs=1e-3)


def test_45_deg_claim_depends_on_assumptions():
    assert th.zenith_of_minimum_relative_sigma(sigma_zenith_rad=DEG, relative_sigma_altitude=0.1) == pytest.approx(45, abs=1e-3)
    # σφ a fixed fraction of φ (the thesis's fig. 1.11 cases): lowest at the zenith.
    assert th.zenith_of_minimum_relative_sigma(sigma_zenith_rad=lambda p: 0.1 * p) == 0.0
    # normalised by slant range instead of horizontal distance: lowest at the zenith.
    assert th.zenith_of_minimum_relative_sigma(sigma_zenith_rad=DEG, normalise="slant") == 0.0


def test_bad_input():
    with pytest.raises(InputError, match="sigma_altitude_m"):
        th.sigma_r_thesis(1000.0, 0.5, 0.0, -1.0, DEG, DEG)
    with pytest.raises(InputError, match="altitude_m"):
        th.sigma_r_full(-10.0, 0.5, 1.0, DEG)
    with pytest.raises(BelowHorizonError, match="zenith_rad"):
        th.sigma_r_full(1000.0, math.radians(95), 1.0, DEG)
    with pytest.raises(InputError, match="sigma_px"):
        th.sigma_zenith_from_pixel("equidistant", 0.5, 300.0, 0.0)
    with pytest.raises(InputError, match="normalise"):
        th.relative_sigma_r(0.5, sigma_zenith_rad=DEG, normalise="nope")


def test_figure_script_writes_pngs(tmp_path):
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[2] / "bench" / "uncertainty_figures.py"
    spec = importlib.util.spec_from_file_location("uncertainty_figures", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main(["--out", str(tmp_path)])
    for name in ("fig_1_10_resolution", "fig_1_11_sigma_r", "fig_1_12_sensitivity", "thesis_vs_full_sigma_r",
                 "relative_uncertainty_minimum"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
