"""Working resolution: the binning factor, and results mapped back to full-size pixels."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from allsky_core.camera import Camera, Mount
from allsky_core.errors import InputError
from allsky_core.lens import Lens
from allsky_core.pipeline import EstimateOptions
from allsky_core.pipeline.estimate import estimate_scene
from allsky_core.pipeline.observation import load_observation
from allsky_core.pipeline.working import (bin_image, map_records_to_full, mask_to_full, scale_calibration,
                                          to_full_px, to_working_px, working_scale)

REF = Path(__file__).resolve().parents[2] / "renders" / "reference" / "equisolid-1000"
EQS = {"projection": "equisolid", "fov_deg": 180.0}


def test_working_scale_keeps_render_sizes_and_bins_full_size_sensors():
    for size in (96, 256, 512, 1024):
        assert working_scale(EQS, size, size, 500.0) == 1
    # the WAHRSIS pair: 101 m apart
    assert working_scale(EQS, 5184, 3456, 101.7) == 3
    assert working_scale(EQS, 6000, 4000, 101.7) == 3
    # a longer baseline allows coarser pixels, up to 0.25 deg; one station: 0.25 deg
    assert working_scale(EQS, 6000, 4000, 1000.0) == working_scale(EQS, 6000, 4000, None) == 6
    # never below 512 px on the short side
    assert working_scale(EQS, 1200, 800, None) == 1


def test_pixel_mapping_and_binning():
    uv = np.array([[0.0, 0.0], [10.3, 7.9]])
    assert np.allclose(to_working_px(to_full_px(uv, 3), 3), uv)
    assert np.allclose(to_full_px([0.0, 0.0], 3), [1.0, 1.0])  # centre of the first 3 x 3 block
    img = np.arange(7 * 8 * 3, dtype=np.uint8).reshape(7, 8, 3)
    b = bin_image(img, 2)
    assert b.shape == (3, 4, 3)
    assert b[1, 2, 0] == round(img[2:4, 4:6, 0].mean())
    m = np.array([[True, False], [False, True]])
    full = mask_to_full(m, 3, (7, 6))
    assert full.shape == (7, 6) and full[:3, :3].all() and not full[:3, 3:].any() and full[6, 5]


def test_scale_calibration_round_trip():
    lens = Lens.from_fov("equisolid", 180.0, 1700.0, 5184, 3456, cx=2600.3, cy=1740.8)
    cam = Camera(lens, Mount(169.5, 1.4, 30.0))
    w = scale_calibration(cam, 3, 1728, 1152)
    assert w.lens.width == 1728 and w.mount == cam.mount
    assert w.lens.f_px == pytest.approx(lens.f_px / 3)
    # a direction projects onto the same place, in the block's pixels
    d = np.array([[0.3, -0.2, 0.9]])
    assert np.allclose(to_full_px(w.project(d)[0], 3), cam.project(d)[0], atol=1e-9)
    back = scale_calibration(w, 1 / 3, 5184, 3456)
    assert back.lens.cx == pytest.approx(lens.cx) and back.lens.f_px == pytest.approx(lens.f_px)


def test_map_records_to_full():
    recs = [{"station": "A+B", "quantity": "cloud_base_altitude_m", "estimate": 1000.0, "sigma": 10.0,
             "pixel": [10.0, 20.0], "blob": [[1.0, 2.0]], "diagnostics": {"n_cloud": 5}},
            {"station": "A", "quantity": "zenith_u_px", "estimate": 100.0, "sigma": 0.5, "ci95": [99.0, 101.0],
             "pixel": None, "diagnostics": {"f_px": 200.0}},
            {"station": "A", "quantity": "horizon_radius_px", "estimate": 300.0, "sigma": 0.5, "diagnostics": {}},
            {"station": "C", "quantity": "zenith_u_px", "estimate": 100.0, "diagnostics": {}}]
    map_records_to_full(recs, {"A": 2, "B": 4, "C": 1})
    assert recs[0]["estimate"] == 1000.0 and recs[0]["pixel"] == [20.5, 40.5] and recs[0]["blob"] == [[2.5, 4.5]]
    assert recs[0]["diagnostics"]["n_cloud"] == 5  # counts stay working counts
    assert recs[1]["estimate"] == 200.5 and recs[1]["sigma"] == 1.0 and recs[1]["ci95"] == [198.5, 202.5]
    assert recs[1]["diagnostics"]["f_px"] == 400.0
    assert recs[2]["estimate"] == 600.0
    assert recs[3]["estimate"] == 100.0


def test_options_validate_working_resolution():
    assert EstimateOptions(working_resolution="3").working_resolution == 3
    assert EstimateOptions(working_resolution="full").working_resolution == "full"
    with pytest.raises(InputError):
        EstimateOptions(working_resolution=0)
    with pytest.raises(InputError):
        EstimateOptions(working_resolution="half")


def _upsampled(obs, k):
    """The observation with every frame enlarged k x k by pixel repetition (a sensor k times finer)."""
    stations = []
    for st in obs.stations:
        frames = tuple(dataclasses.replace(f, image=np.repeat(np.repeat(f.image, k, 0), k, 1)) for f in st.frames)
        h, w = frames[0].image.shape[:2]
        stations.append(dataclasses.replace(st, frames=frames, lens_spec=dict(st.lens_spec, width=w, height=h)))
    return dataclasses.replace(obs, stations=tuple(stations))


def test_binned_run_maps_back_to_full_size_pixels():
    """On a 2x pixel-repeated pair, binning by 2 sees exactly the original frames: the estimates are
    the original run's, with every pixel mapped to the 2x image."""
    obs = load_observation(REF)
    opts = EstimateOptions(compare_segmentations=(), working_resolution=2)
    base = estimate_scene(obs, dataclasses.replace(opts, working_resolution="full"))
    big = estimate_scene(_upsampled(obs, 2), opts)
    assert big["working_resolution"]["A"] == {"scale": 2, "full_px": [512, 512], "working_px": [256, 256],
                                              "native_pitch_deg": pytest.approx(0.3165, abs=1e-3),
                                              "working_pitch_deg": pytest.approx(0.633, abs=2e-3)}
    assert len(big["records"]) == len(base["records"])
    n_pix = 0
    for a, b in zip(base["records"], big["records"]):
        assert (a["estimator"], a["method"], a["quantity"], a["station"], a["status"]) == \
               (b["estimator"], b["method"], b["quantity"], b["station"], b["status"])
        if a["pixel"] is not None:
            assert np.allclose(to_full_px(a["pixel"], 2), b["pixel"])
            n_pix += 1
        if a["quantity"] in ("zenith_u_px", "zenith_v_px"):
            assert b["estimate"] == pytest.approx(2 * a["estimate"] + 0.5)
        elif a["quantity"] == "horizon_radius_px":
            assert b["estimate"] == pytest.approx(2 * a["estimate"])
        elif a["estimate"] is not None:
            assert b["estimate"] == pytest.approx(a["estimate"], rel=1e-9, abs=1e-9)
    assert n_pix > 0
