"""Planning maps, baseline recommendation and the ``allsky plan`` command."""

import json

import numpy as np
import pytest

from allsky_core.errors import BelowHorizonError, InputError
from allsky_core.uncertainty import planning as pl
from synth.cli import main


def small_spec(**kw):
    d = dict(size_px=256, base_min_m=800.0, base_max_m=2000.0)
    d.update(kw)
    return pl.PlanSpec(**d)


def test_map_matches_point_prediction_and_symmetry():
    spec = small_spec()
    m = pl.predict_map(spec, 1000.0, 1200.0, grid=11)
    assert m.sigma_base_m.shape == (11, 11)
    g = 5
    p = pl.predict_points(spec, 1000.0, [[m.east_m[g], m.north_m[g], 1200.0]])
    assert m.sigma_base_m[g, g] == pytest.approx(p.sigma[0, 2])
    # mirror symmetry about the baseline (north -> -north)
    np.testing.assert_allclose(m.sigma_base_m, m.sigma_base_m[::-1], rtol=1e-6, equal_nan=True)
    assert 0 < m.coverage <= 1


def test_sigma_scales_with_mounting_and_pixel_sigma():
    """All inputs scaled by 2 -> every σ doubles (first order is linear in the input σ)."""
    a = pl.predict_points(small_spec(), 1000.0, [[500.0, 700.0, 1500.0]])
    b = pl.predict_points(small_spec(pixel_sigma_px=1.0, heading_sigma_deg=2.0, tilt_sigma_deg=1.0), 1000.0,
                          [[500.0, 700.0, 1500.0]])
    np.testing.assert_allclose(b.sigma, 2 * a.sigma, rtol=1e-9)


def test_recommend_baseline_trade_off():
    spec = small_spec()
    c = pl.recommend_baseline(spec, baselines_m=np.geomspace(100, 20000, 9), grid=11, refine=False)
    finite = np.isfinite(c.objective)
    assert finite.any() and not finite.all()  # very long baselines do not measure half the region
    assert c.baseline_m == c.baselines_m[np.nanargmin(np.where(finite, c.objective, np.nan))]
    # short baselines are worse than the recommended one
    assert c.objective[0] > 2 * c.objective.min()


@pytest.mark.parametrize(
    "kw, err, match",
    [
        (dict(pixel_sigma_px=0.0), InputError, "pixel_sigma_px"),
        (dict(heading_sigma_deg=-1.0), InputError, "heading_sigma_deg"),
        (dict(base_min_m=0.0), InputError, "base_min_m"),
        (dict(base_min_m=3000.0, base_max_m=1000.0), InputError, "base_min_m"),
        (dict(max_zenith_deg=85.0, fov_deg=160.0), BelowHorizonError, "outside the field of view"),
        (dict(projection="fisheye9"), InputError, "projection"),
    ],
)
def test_spec_errors(kw, err, match):
    with pytest.raises(err, match=match):
        small_spec(**kw)


def test_point_errors():
    with pytest.raises(InputError, match="points_enu_m"):
        pl.predict_points(small_spec(), 1000.0, [[0.0, 0.0, -100.0]])
    with pytest.raises(InputError, match="baseline_m"):
        pl.predict_points(small_spec(), 0.0, [[0.0, 0.0, 1000.0]])
    with pytest.raises(BelowHorizonError, match="field of view"):
        pl.predict_points(small_spec(fov_deg=120.0, max_zenith_deg=50.0), 1000.0, [[30000.0, 0.0, 1000.0]])


def test_cli_plan_writes_outputs(tmp_path):
    out = tmp_path / "plan"
    rc = main(["plan", "--size", "256", "--baseline", "700", "--base-min", "800", "--base-max", "2000",
               "--grid", "11", "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "plan.json").read_text())
    assert doc["baseline_m"] == 700.0 and not doc["baseline_recommended"]
    assert len(doc["summaries"]) == 3
    s = doc["summaries"][0]
    assert s["base_m"] == 800.0 and s["median_sigma_base_m"] > 0 and s["median_sigma_horizontal_m"] > 0
    assert (out / "plan_map.png").stat().st_size > 1000 and (out / "plan_baseline.png").stat().st_size > 1000


@pytest.mark.parametrize(
    "args, match",
    [
        (["--pixel-sigma", "0"], "pixel_sigma_px"),
        (["--tilt-sigma", "-0.5"], "tilt_sigma_deg"),
        (["--base-min", "-10"], "base_min_m"),
        (["--fov", "150", "--max-zenith", "80"], "field of view"),
        (["--baseline", "0"], "baseline_m"),
    ],
)
def test_cli_plan_errors_exit_2(tmp_path, capsys, args, match):
    rc = main(["plan", "--size", "128", "--grid", "5", "--out", str(tmp_path / "p"), *args])
    assert rc == 2
    assert match in capsys.readouterr().err
