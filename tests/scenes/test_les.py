"""LES cloud fields: a tiny LES-like field written to netCDF, read, labelled, placed and rendered.

The field: two separate blobs of liquid water (a mixing ratio q_l in g/kg, MicroHH/DALES-like
names ``ql``, ``rhoref``, dims ``time, z, y, x``) on a 25 m grid with stretched heights, so
the truth (bases, tops, two clouds, cover) is known by construction.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from synth import les
from synth.scene import SceneError, load_scene, read_scene_dict

DX = 25.0


def _field():
    x = (np.arange(40) + 0.5) * DX  # 1000 m
    y = (np.arange(32) + 0.5) * DX  # 800 m
    # stretched heights: 20 m below 1400 m, 30 m above
    z = np.concatenate([np.arange(1000.0, 1400.0, 20.0), np.arange(1400.0, 2000.0, 30.0)])
    Z, Y, X = np.meshgrid(z, y, x, indexing="ij")
    ql = np.zeros((2,) + Z.shape)
    # cloud 1: base 1100 m, top 1500 m, centred (300, 400); cloud 2: base 1200 m, top 1700 m, at (750, 400)
    for (cx, cy, zb, zt, r) in ((300.0, 400.0, 1100.0, 1500.0, 150.0), (750.0, 400.0, 1200.0, 1700.0, 120.0)):
        inside = ((X - cx) ** 2 + (Y - cy) ** 2 < r * r) & (Z >= zb) & (Z <= zt)
        ql[:, inside] = 1.5e-3 * (Z[inside] - zb + 10.0) / 1000.0 * 1e3  # g/kg, adiabatic-like
    ql[0] *= 0.5  # another time
    return x, y, z, ql


def write_les(path, engine="h5netcdf", **kw):
    import xarray as xr

    x, y, z, ql = _field()
    rho = 1.2 * np.exp(-z / 8500.0)
    ds = xr.Dataset(
        {"ql": (("time", "z", "y", "x"), ql, {"units": "g/kg", "long_name": "liquid water mixing ratio"}),
         "rhoref": (("z",), rho, {"units": "kg m-3"})},
        coords={"time": ("time", [0.0, 60.0], {"units": "s"}), "z": ("z", z, {"units": "m"}),
                "y": ("y", y, {"units": "m"}), "x": ("x", x, {"units": "m"})},
    )
    ds.to_netcdf(path, engine=engine)
    return path


@pytest.mark.parametrize("engine", ["h5netcdf", "scipy"])
def test_load_reads_ql_times_density_on_a_uniform_grid(tmp_path, engine):
    p = write_les(tmp_path / f"les_{engine}.nc", engine)
    f = les.load_les(p, time_index=1)
    assert f.lwc.shape[1:] == (32, 40)
    assert np.allclose(np.diff(f.z), 20.0)  # resampled to the finest spacing
    x, y, z, ql = _field()
    # LWC = ql [kg/kg] x rho at the same height
    k = int(np.argmin(np.abs(f.z - 1300.0)))
    rho = 1.2 * np.exp(-f.z[k] / 8500.0)
    assert f.lwc[k, 16, 12] == pytest.approx(1.5e-3 * (1300.0 - 1100.0 + 10.0) / 1000.0 * rho, rel=1e-6)
    assert les.load_les(p, time_index=0).lwc.max() == pytest.approx(0.5 * f.lwc.max())


def test_labels_bases_tops_and_cover(tmp_path):
    f = les.load_les(write_les(tmp_path / "f.nc"), time_index=1)
    labels, clouds = les.label_clouds(f, 1e-5)
    assert len(clouds) == 2
    a, b = sorted(clouds, key=lambda c: c.centre_xy_m[0])
    # the lower face of the lowest cloudy cell (20 m cells there); the top: above 1400 m the file's
    # 30 m levels are resampled linearly to 20 m, so the top lies within the file's cell above the
    # last cloudy level (1490 m, 1700 m), plus half a 20 m cell
    assert a.base_m == pytest.approx(1100.0 - 10.0, abs=0.01) and b.base_m == pytest.approx(1200.0 - 10.0, abs=0.01)
    assert 1490.0 < a.top_m <= 1530.0 and 1700.0 < b.top_m <= 1740.0
    assert a.centre_xy_m[0] == pytest.approx(300.0, abs=DX) and b.centre_xy_m[0] == pytest.approx(750.0, abs=DX)
    cols = np.pi * (150**2 + 120**2) / (1000.0 * 800.0)
    assert les.cloud_cover(labels) == pytest.approx(cols, rel=0.1)


def test_bad_input_names_file_and_variable(tmp_path):
    p = write_les(tmp_path / "f.nc")
    with pytest.raises(les.LesError, match="no variable 'qc'"):
        les.load_les(p, ql_variable="qc")
    with pytest.raises(les.LesError, match="time_index 5 out of range"):
        les.load_les(p, time_index=5)
    with pytest.raises(les.LesError, match="not found"):
        les.load_les(tmp_path / "missing.nc")
    (tmp_path / "junk.nc").write_text("not netcdf")
    with pytest.raises(les.LesError, match="not a readable netCDF"):
        les.load_les(tmp_path / "junk.nc")
    import xarray as xr

    xr.Dataset({"lwc": (("z", "y", "x"), np.ones((3, 3, 3)), {"units": "furlongs"})},
               coords={"z": [0.0, 1.0, 2.0], "y": [0.0, 1.0, 2.0], "x": [0.0, 1.0, 2.0]}).to_netcdf(
        tmp_path / "u.nc", engine="h5netcdf")
    with pytest.raises(les.LesError, match="units 'furlongs'"):
        les.load_les(tmp_path / "u.nc")


def _scene(path, **entry):
    d, _ = read_scene_dict("test_pair")
    d = copy.deepcopy(d)
    d["clouds"] = [{"type": "les", "path": str(path), "time_index": 1, "threshold_g_m3": 0.01,
                    "centre_enu_m": [0.0, 1200.0], **entry}]
    d["render"].update(representation="volume", max_depth=32)
    d["wind"] = {"speed_mps": 10.0, "direction_deg": 270.0}
    return d


def test_scene_entry_validates():
    with pytest.raises(SceneError, match="clouds\\[0\\].les"):
        load_scene(_scene("x.nc", surface_altitude_m=0.0, base_altitude_m=900.0))
    with pytest.raises(SceneError, match="threshold_g_m3"):
        load_scene(_scene("x.nc", threshold_g_m3=-1))


def test_render_places_the_field_and_takes_the_truth_from_it(tmp_path):
    from synth.render import render_scene

    p = write_les(tmp_path / "f.nc")
    d = _scene(p, base_altitude_m=1500.0)  # the lowest base lands at 1500 m above sea level
    out = render_scene(d, tmp_path / "r", size=48, spp=2, stations="A", progress=False)
    t = json.loads((out / "A" / "truth" / "truth.json").read_text())
    fr = t["frames"][0]
    clouds = sorted(fr["clouds"], key=lambda c: c["base_altitude_m"])
    assert len(clouds) == 2
    assert clouds[0]["base_altitude_m"] == pytest.approx(1500.0, abs=0.01)
    assert clouds[1]["base_altitude_m"] == pytest.approx(1600.0, abs=0.01)  # 100 m higher in the field
    assert all(c["representation"] == "volume" for c in clouds)
    assert fr["les"][0]["cloud_cover"] == pytest.approx(np.pi * (150**2 + 120**2) / 8e5, rel=0.1)
    arr = np.load(out / "A" / "truth" / "frame_000.npz")
    hit = arr["cloud_id"] > 0
    assert hit.any()
    z = arr["altitude_m"][hit]
    assert z.min() >= 1500.0 - 15.0  # nothing of the clouds below the lowest base (marching cubes: < a cell)
    assert "type = \"les\"" in (out / "scene.toml").read_text()


def test_wind_moves_the_les_clouds(tmp_path):
    from synth.render import build_cloud_geometry, cloud_displacement_m, resolve_clouds

    p = write_les(tmp_path / "f.nc")
    d = _scene(p)
    d["time"] = {"times": ["2026-06-21T10:30:00Z", "2026-06-21T10:31:00Z"]}
    s = load_scene(d)
    clouds = resolve_clouds(s)
    g = build_cloud_geometry(s, clouds)
    disp = cloud_displacement_m(s, s.frames_utc[1])
    assert disp[0] == pytest.approx(600.0)  # from the west at 10 m/s for 60 s
    moved = g[0].translated(disp)
    assert np.allclose(moved.bounds - g[0].bounds, [disp, disp])
