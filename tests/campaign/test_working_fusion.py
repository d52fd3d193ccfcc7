"""Brackets fused at the working resolution: reading binned, the ingest option, the loader, calibrate."""

import json

import numpy as np
import pytest

from allsky_core.campaign.brackets import fuse_bracket, fuse_mertens
from allsky_core.campaign.ingest import ingest_campaign
from allsky_core.errors import InputError
from allsky_core.pipeline import load_observation, working
from allsky_core.pipeline.observation import read_image_uint8
from wahrsis_data import SMALL, campaign_dict  # noqa: F401 (fixtures)

MEMBERS = [SMALL / "wahrsis3" / f"2015-10-29-12-58-01-wahrsis3-{k}.jpg" for k in ("low", "med", "high")]


def test_read_binned_exact_for_odd_factors():
    full = read_image_uint8(MEMBERS[1])
    got = working.read_binned(MEMBERS[1], 3, full.shape[:2])
    assert got.shape == (full.shape[0] // 3, full.shape[1] // 3, 3)
    assert np.array_equal(got, working.bin_image(full, 3))
    assert working.reduced_decode_factor(MEMBERS[1], 3) == 1


@pytest.mark.parametrize("s", [2, 4, 6])
def test_read_binned_reduced_decode_close_to_area_binning(s):
    full = read_image_uint8(MEMBERS[1])
    ref = working.bin_image(full, s)
    assert np.array_equal(working.read_binned(MEMBERS[1], s, full.shape[:2]), ref)  # the default: exact
    # JPEG decoded at 1/2 or 1/4 in the DCT domain, then binned: close to the block means on average.
    # Bounds chosen before the test first ran: 1.5 DN on average and 12 DN at most; the maximum failed
    # (29 DN in a few pixels here, 24-34 DN at full size), so reduced decoding is an option, off by
    # default, and only the mean is asserted.
    got = working.read_binned(MEMBERS[1], s, full.shape[:2], reduced_decode=True)
    assert got.shape == ref.shape and got.dtype == np.uint8
    assert np.abs(got.astype(int) - ref).mean() <= 1.5
    assert working.reduced_decode_factor(MEMBERS[1], s) == (4 if s == 4 else 2)


def test_read_binned_checks_the_size():
    with pytest.raises(InputError, match="expected 100x100"):
        working.read_binned(MEMBERS[1], 3, (100, 100))
    with pytest.raises(InputError, match="not 100x100"):
        working.read_binned(MEMBERS[1], 2, (100, 100), reduced_decode=True)


def _ingest(tmp_path, campaign_dict, monkeypatch, s, **kw):
    monkeypatch.setattr(working, "working_scale", lambda *a, **k: s)  # the pair's copies are too small to bin
    campaign_dict["fused_format"] = "png"  # lossless, so that the fused pixels can be compared
    out = tmp_path / f"ingest_{s}_{kw.get('fuse_resolution', 'default')}"
    doc = ingest_campaign(campaign_dict, out, SMALL, progress=False, **kw)
    return out, doc


def test_ingest_fuses_binned_members(tmp_path, campaign_dict, monkeypatch):
    out, doc = _ingest(tmp_path, campaign_dict, monkeypatch, 3)
    assert doc["fuse_resolution"] == "working" and doc["fuse_binned"] == {"wahrsis3": 3, "wahrsis4": 3}
    obs_doc = json.loads((out / "wahrsis3" / "observation.json").read_text())
    fr = obs_doc["frames"][0]
    assert fr["binned"] == 3 and fr["fusion"]["resolution"] == "working" and len(fr["brackets"]) == 3
    assert (obs_doc["lens"]["width"], obs_doc["lens"]["height"]) == (648, 432)  # the full size stays
    fused = read_image_uint8(out / "wahrsis3" / fr["image"])
    members = [working.bin_image(read_image_uint8(p), 3) for p in MEMBERS]
    ref = fuse_mertens(members)
    assert fused.shape == (144, 216, 3)
    assert np.abs(fused.astype(int) - ref).max() <= 1  # OpenCV's threads: 1 DN in a few pixels

    obs = load_observation(out)
    st = obs.station("wahrsis3")
    assert st.binned == 3 and st.image_shape == (432, 648) and st.frames[0].image.shape == (144, 216, 3)
    assert working.choose_scales(obs, "auto") == {"wahrsis3": 3, "wahrsis4": 3}
    with pytest.raises(InputError, match="fused binned x3 at ingest"):
        working.choose_scales(obs, "full")
    wobs, view = working.working_observation(obs, {"wahrsis3": 3, "wahrsis4": 3})
    w3 = wobs.station("wahrsis3")
    assert w3.frames[0].image is st.frames[0].image and w3.binned == 1 and w3.image_shape == (144, 216)
    assert view.full_shapes["wahrsis3"] == (432, 648) and view.working_shapes["wahrsis3"] == (144, 216)

    # calibrate fuses the bracket again at full size
    from synth.commands.calibrate import full_size_image

    full = full_size_image(out / "wahrsis3", fr, "observation.json")
    again = fuse_bracket("mertens", [read_image_uint8(p) for p in MEMBERS], strip_rows=1024)
    assert full.shape == (432, 648, 3) and np.abs(full.astype(int) - again).max() <= 1


def test_full_fusion_keeps_the_old_ingest(tmp_path, campaign_dict, monkeypatch):
    out, doc = _ingest(tmp_path, campaign_dict, monkeypatch, 3, fuse_resolution="full")
    assert doc["fuse_resolution"] == "full" and doc["fuse_binned"] == {"wahrsis3": 1, "wahrsis4": 1}
    fr = json.loads((out / "wahrsis3" / "observation.json").read_text())["frames"][0]
    assert "binned" not in fr and fr["fusion"]["resolution"] == "full"
    fused = read_image_uint8(out / "wahrsis3" / fr["image"])
    ref = fuse_mertens([read_image_uint8(p) for p in MEMBERS])
    assert fused.shape == (432, 648, 3) and np.abs(fused.astype(int) - ref).max() <= 1
    assert load_observation(out).station("wahrsis3").binned == 1


def test_unbinned_stations_fuse_at_full_size(tmp_path, campaign_dict, monkeypatch):
    # s = 1 (every render, and these copies): the working option changes nothing
    out, doc = _ingest(tmp_path, campaign_dict, monkeypatch, 1)
    fr = json.loads((out / "wahrsis3" / "observation.json").read_text())["frames"][0]
    assert "binned" not in fr and fr["image"] == "frame_000_mertens.png"


def test_loader_refuses_a_wrong_binned_size(tmp_path, campaign_dict, monkeypatch):
    out, _ = _ingest(tmp_path, campaign_dict, monkeypatch, 3)
    path = out / "wahrsis3" / "observation.json"
    doc = json.loads(path.read_text())
    doc["frames"][0]["binned"] = 2
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"frames\[0\]\.image is 216x144 px; binned x2 .* must be 324x216"):
        load_observation(out)


def test_calibrate_sees_the_full_fusion_ingests_pixels(tmp_path, campaign_dict, monkeypatch):
    # JPEG fused frames: calibrate's full-size fusion goes through the same JPEG as `--full-fusion`
    # writes (bounds chosen before the test ran: OpenCV's threads move 1 DN in a few pixels, which
    # the JPEG may spread over their 8 x 8 blocks)
    from synth.commands.calibrate import full_size_image

    monkeypatch.setattr(working, "working_scale", lambda *a, **k: 3)
    w = tmp_path / "w"
    f = tmp_path / "f"
    ingest_campaign(campaign_dict, w, SMALL, progress=False)
    ingest_campaign(campaign_dict, f, SMALL, progress=False, fuse_resolution="full")
    fw = json.loads((w / "wahrsis4" / "observation.json").read_text())["frames"][0]
    ff = json.loads((f / "wahrsis4" / "observation.json").read_text())["frames"][0]
    assert fw["binned"] == 3 and fw["fusion"]["format"] == "jpeg"
    got = full_size_image(w / "wahrsis4", fw, "observation.json")
    ref = read_image_uint8(f / "wahrsis4" / ff["image"])
    d = np.abs(got.astype(int) - ref)
    assert got.shape == ref.shape == (500, 750, 3)
    assert d.mean() < 0.01 and d.max() <= 3


def test_estimate_and_report_on_binned_frames(tmp_path, campaign_dict, monkeypatch):
    # end to end on frames fused binned at ingest: the estimate takes them as its working frames and
    # maps its pixels back to full size; the report draws the masks and the map over the binned frames
    from allsky_core.pipeline.estimate import estimate_dir
    from allsky_core.pipeline.report import write_field_report

    out, _ = _ingest(tmp_path, campaign_dict, monkeypatch, 2)
    doc = json.loads(estimate_dir(out, calibration="none").read_text())
    assert doc["working_resolution"]["wahrsis3"] == {**doc["working_resolution"]["wahrsis3"], "scale": 2,
                                                     "full_px": [648, 432], "working_px": [324, 216]}
    zen_u = [r for r in doc["records"] if r["quantity"] == "zenith_u_px" and r["status"] == "ok"]
    assert zen_u and all(0 < r["estimate"] < 648 for r in zen_u)  # full-size pixels
    mask = read_image_uint8(out / "products" / "wahrsis3" / "cloud_mask_000.png")
    assert mask.shape[:2] == (216, 324)  # the products' masks are the working resolution's, as before
    report = write_field_report(out)
    assert report.is_file() and (out / "report" / "overlay_wahrsis3.png").is_file()
