"""Which cloud optics the geometry benchmark and the campaign-like scene render (no rendering here).

``bench/bench_geometry.py``'s default volume is the microphysical one (Mie phase function truncated
at 10 deg, max_depth 64, OIDN), the old bulk volume stays selectable as ``volume_bulk`` and keeps its
render folders' names; ``scenes/wahrsis_like.toml`` has microphysical volume cumulus and
``scenes/wahrsis_like_surface.toml`` is the same scene with surface meshes.
"""

from __future__ import annotations

import pathlib
import sys

import pytest

from synth.scene import load_scene, read_scene_dict

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "bench"))


def test_bench_geometry_default_volume_is_microphysical(tmp_path):
    import bench_geometry as bg

    mp = load_scene(bg.scene_dict("equisolid", "volume", 64, 4, clouds=bg.CLOUDS))
    bulk = load_scene(bg.scene_dict("equisolid", "volume_bulk", 64, 4, clouds=bg.CLOUDS))
    surf = load_scene(bg.scene_dict("equisolid", "surface", 64, 4, clouds=bg.CLOUDS))
    assert (mp.render.representation, mp.render.optics, mp.render.max_depth, mp.render.denoise) == (
        "volume", "microphysical", 64, True)
    assert mp.render.microphysics_spec.peak_truncation_deg == pytest.approx(10.0)
    assert (bulk.render.representation, bulk.render.optics, bulk.render.max_depth, bool(bulk.render.denoise)) == (
        "volume", "bulk", 32, False)
    assert (surf.render.representation, surf.render.max_depth) == ("surface", 4)
    # the same clouds, cameras and stations in every variant
    for other in (bulk, surf):
        assert [c.model_dump() for c in other.clouds] == [c.model_dump() for c in mp.clouds]
        assert [s.model_dump() for s in other.stations] == [s.model_dump() for s in mp.stations]
    # the bulk renders keep the old folder names (caches stay valid); the microphysical ones do not share them
    old = tmp_path / "equisolid_volume_256_16_br0.5" / "B"
    old.mkdir(parents=True)
    (old / "observation.json").write_text("{}")  # a cached bulk render under the old name: reused, not redrawn
    assert bg.case_dir(tmp_path, "equisolid", "volume_bulk", 256, 16, base_rounding=0.5) == old.parent
    assert bg.CASE_NAMES["volume"] != "volume"
    with pytest.raises(SystemExit):
        bg.main(["--rep", "cotton", "--far-edge-floor"])


def test_campaign_like_scene_has_microphysical_volumes_and_a_surface_twin():
    vol, surf = load_scene("wahrsis_like"), load_scene("wahrsis_like_surface")
    assert (vol.render.representation, vol.render.optics, vol.render.denoise) == ("volume", "microphysical", True)
    assert vol.render.max_depth >= 64
    assert vol.render.microphysics_spec.peak_truncation_deg == pytest.approx(10.0)
    assert surf.render.representation == "surface"
    dv, _ = read_scene_dict("wahrsis_like")
    ds, _ = read_scene_dict("wahrsis_like_surface")
    for key in ("site", "time", "sky", "ground", "stations", "obstacles", "clouds"):
        assert dv[key] == ds[key], key  # only the clouds' optics differ
