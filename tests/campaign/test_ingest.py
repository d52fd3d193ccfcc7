"""Fusion on the downscaled pair, the all-or-nothing write, and `allsky ingest` end to end."""

import json
import os
import shutil

import numpy as np
import pytest
from PIL import Image

import allsky_core.campaign.ingest as ingest_mod
from allsky_core.campaign.brackets import fuse_bracket, fuse_debevec, fuse_mertens
from allsky_core.campaign.ingest import MARKER, ingest_campaign
from allsky_core.campaign.schema import CampaignError
from allsky_core.io import read_image
from allsky_core.pipeline import load_observation
from wahrsis_data import CAMPAIGN, SMALL, campaign_dict  # noqa: F401 (fixtures)
from synth.cli import main

EXPOSURES = {"wahrsis3": [1 / 2000, 1 / 500, 1 / 125], "wahrsis4": [1 / 1250, 1 / 320, 1 / 80]}


def _bracket(station):
    return [read_image(SMALL / station / f"2015-10-29-12-58-01-{station}-{k}.jpg") for k in ("low", "med", "high")]


def _disc(img):
    h, w = img.shape[:2]
    y, x = np.mgrid[:h, :w]
    return (x - (w - 1) / 2) ** 2 + (y - (h - 1) / 2) ** 2 < (0.35 * h) ** 2


@pytest.mark.parametrize("station", ["wahrsis3", "wahrsis4"])
@pytest.mark.parametrize("method", ["mertens", "debevec"])
def test_fusion_on_downscaled_pair(station, method):
    ims = _bracket(station)
    fused = fuse_bracket(method, ims, EXPOSURES[station])
    assert fused.shape == ims[0].shape and fused.dtype == np.uint8
    again = fuse_bracket(method, ims, EXPOSURES[station])  # repeatable (OpenCV's threads: 1 DN in a few pixels)
    assert np.abs(fused.astype(int) - again).max() <= 1 and (fused != again).mean() < 1e-4
    inside = _disc(fused)
    grey = [im[inside].mean(axis=1) for im in (*ims, fused)]
    # the fused sky lies between the shortest and the longest exposure, with fewer clipped pixels than the longest
    assert grey[0].mean() < grey[3].mean() < grey[2].mean()
    assert (grey[3] >= 250).mean() < (grey[2] >= 250).mean()


@pytest.mark.parametrize("station", ["wahrsis3", "wahrsis4"])
def test_mertens_strips_match_one_pass(station):
    import cv2

    ims = _bracket(station)  # 432 and 500 rows
    one = fuse_mertens(ims, strip_rows=None)
    # up to strip_rows + 2 overlap_rows rows: OpenCV's one pass, unchanged (up to its threads'
    # 1 DN in a few pixels, as in test_fusion_on_downscaled_pair)
    ref = cv2.createMergeMertens().process([np.ascontiguousarray(im[..., ::-1]) for im in ims])
    ref = (np.clip(ref[..., ::-1], 0, 1) * 255 + 0.5).astype(np.uint8)
    for other in (fuse_mertens(ims, strip_rows=ims[0].shape[0] - 64, overlap_rows=32), ref):
        d = np.abs(one.astype(int) - other)
        assert d.max() <= 1 and (d > 0).mean() < 1e-4
    # taller images in strips (here 96 rows, 48 of overlap, as 1024 / 512 at full size): close to one
    # pass (bounds chosen from the full-size pair, max 10 DN, mean 1.4 DN, before this test ran)
    strips = fuse_mertens(ims, strip_rows=96, overlap_rows=48)
    d = np.abs(strips.astype(int) - one)
    assert strips.shape == one.shape and strips.dtype == np.uint8
    assert d.mean() <= 3.0 and d.max() <= 16


@pytest.mark.parametrize("station", ["wahrsis3", "wahrsis4"])
def test_mertens_tiles_of_wide_images_match_the_strips(station):
    # wider than max_strip_width: tiles, the overlap on both sides (here 304 columns of core in
    # 400-column tiles; 3072 in 4096 at full size). On the pair resampled to 61 MP (9504 x 6336)
    # the tiles differ from full-width strips by 1.5 DN on average, 13 at most; at this size by
    # 0.5 / 0.9 on average and 9 / 14 at most (measured before the bounds were set). Narrower
    # images are untouched by the width limit.
    ims = _bracket(station)
    strips = fuse_mertens(ims, strip_rows=96, overlap_rows=48)
    tiles = fuse_mertens(ims, strip_rows=96, overlap_rows=48, max_strip_width=400, tile_width=400)
    d = np.abs(tiles.astype(int) - strips)
    assert tiles.shape == strips.shape and tiles.dtype == np.uint8
    assert d.mean() <= 1.0 and d.max() <= 16
    assert np.array_equal(fuse_mertens(ims, strip_rows=96, overlap_rows=48, max_strip_width=ims[0].shape[1]), strips)
    with pytest.raises(CampaignError.__mro__[1], match="tile_width"):
        fuse_mertens(ims, strip_rows=96, overlap_rows=48, max_strip_width=96, tile_width=96)


def test_fusion_refuses_bad_brackets():
    ims = _bracket("wahrsis3")
    with pytest.raises(CampaignError.__mro__[1], match="different shapes"):
        fuse_mertens([ims[0], ims[1][:-1]])
    with pytest.raises(CampaignError.__mro__[1], match="positive numbers"):
        fuse_debevec(ims, [0.001, 0.0, 0.01])


def _ingest_cli(out, *extra, campaign=CAMPAIGN, images=SMALL):
    return main(["ingest", str(campaign), "--images", str(images), "--out", str(out), "--no-progress", *extra])


def test_end_to_end_ingest_and_load(tmp_path, capsys):
    out = tmp_path / "obs"
    assert _ingest_cli(out) == 0
    text = capsys.readouterr().out
    assert "2 frame" not in text and "wahrsis3" in text and "1 matched frame" in text
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "wahrsis3", "wahrsis4"]
    marker = json.loads((out / MARKER).read_text())
    assert marker["format"] == "allsky-ingest/1" and marker["fuse"] == "mertens"
    assert marker["estimate"] == {"pair_heading": True}  # the campaign's [estimate] defaults
    from allsky_core.campaign.ingest import ingest_estimate_defaults
    from allsky_core.errors import InputError
    assert ingest_estimate_defaults(out) == {"pair_heading": True} and ingest_estimate_defaults(tmp_path) == {}
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / MARKER).write_text(json.dumps({"estimate": {"pair_heading": 1}}))
    with pytest.raises(InputError, match="field 'estimate'"):
        ingest_estimate_defaults(bad)
    obs = load_observation(out)
    assert obs.scene == "wahrsis" and [s.name for s in obs.stations] == ["wahrsis3", "wahrsis4"]
    w3, w4 = obs.stations
    assert w3.image_shape == (432, 648) and w4.image_shape == (500, 750)
    assert w3.lens_spec == {"projection": "equisolid", "fov_deg": 180.0, "width": 648, "height": 432}
    assert w3.mount is None and w3.camera == {"make": "Canon", "model": "Canon EOS 700D"}
    assert w4.camera["model"] == "Canon EOS 750D" and w3.campaign == "wahrsis"
    f = w3.frames[0]
    assert f.image_name == "frame_000_mertens.jpg" and f.utc.startswith("2015-10-29T04:58:01")
    assert f.local_time.startswith("2015-10-29T12:58:01") and f.local_time.endswith("+08:00")
    assert [(m.label, m.exposure_s) for m in f.brackets] == list(zip(("low", "med", "high"), EXPOSURES["wahrsis3"]))
    assert all(os.path.isabs(m.image_name) for m in f.brackets)  # referenced where they lie
    members = f.load_brackets()
    assert [t for _, t in members] == EXPOSURES["wahrsis3"]
    assert all(im.shape == (432, 648, 3) and im.dtype == np.uint8 for im, _ in members)
    assert np.array_equal(members[1][0], read_image(SMALL / "wahrsis3" / "2015-10-29-12-58-01-wahrsis3-med.jpg"))
    enu = obs.positions_enu_m()["wahrsis4"]
    assert enu == pytest.approx([-2.334, 101.373, -8.04], abs=1e-6)


def test_copy_without_fusion_reads_default_member(tmp_path, campaign_dict):
    import tomli_w

    campaign_dict.update(fuse="none", default_exposure="high")
    camp = tmp_path / "c.toml"
    camp.write_text(tomli_w.dumps(campaign_dict))
    out = tmp_path / "obs"
    assert _ingest_cli(out, "--copy", campaign=camp) == 0
    doc = json.loads((out / "wahrsis4" / "observation.json").read_text())
    fr = doc["frames"][0]
    assert fr["image"] == "images/2015-10-29-12-58-01-wahrsis4-high.jpg" and fr["exposure_s"] == 0.0125
    assert fr["default_exposure"] == "high" and "fusion" not in fr
    assert (out / "wahrsis4" / fr["image"]).is_file()
    obs = load_observation(out)
    assert obs.station("wahrsis4").frames[0].exposure_s == 0.0125
    assert np.array_equal(obs.station("wahrsis4").frames[0].image,
                          read_image(SMALL / "wahrsis4" / "2015-10-29-12-58-01-wahrsis4-high.jpg"))


def test_refuses_foreign_folder_and_needs_force(tmp_path, capsys):
    out = tmp_path / "obs"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert _ingest_cli(out) == 2
    err = capsys.readouterr().err
    assert "not the output of a previous ingest" in err and err.count("\n") == 1
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _ingest_cli(empty) == 0  # an empty folder is fine
    assert _ingest_cli(empty) == 2 and "pass --force" in capsys.readouterr().err
    (empty / "wahrsis3" / "stale.txt").write_text("old")
    assert _ingest_cli(empty, "--force") == 0
    assert not (empty / "wahrsis3" / "stale.txt").exists()  # replaced whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "obs"]  # no temporary left


def test_all_or_nothing(tmp_path, monkeypatch):
    calls = []
    real = ingest_mod._fuse_frame

    def failing(fr, method, dest, camp, binned=1):
        calls.append(fr.station)
        if len(calls) == 2:
            raise OSError("disk full")
        return real(fr, method, dest, camp, binned)

    monkeypatch.setattr(ingest_mod, "_fuse_frame", failing)
    out = tmp_path / "obs"
    with pytest.raises(OSError, match="disk full"):
        ingest_campaign(CAMPAIGN, out, SMALL, progress=False)
    assert calls == ["wahrsis3", "wahrsis4"]
    assert list(tmp_path.iterdir()) == []  # neither the first station nor a temporary folder
    # a previous output survives a failed --force
    monkeypatch.setattr(ingest_mod, "_fuse_frame", real)
    ingest_campaign(CAMPAIGN, out, SMALL, progress=False)
    before = (out / "wahrsis3" / "observation.json").read_bytes()
    calls.clear()
    monkeypatch.setattr(ingest_mod, "_fuse_frame", failing)
    with pytest.raises(OSError):
        ingest_campaign(CAMPAIGN, out, SMALL, progress=False, force=True)
    assert (out / "wahrsis3" / "observation.json").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["obs"]


def _copy_pair(tmp_path, rename=None):
    root = tmp_path / "img"
    for st in ("wahrsis3", "wahrsis4"):
        shutil.copytree(SMALL / st, root / st)
    return root


def _check_fails(tmp_path, capsys, root, match, campaign=CAMPAIGN):
    out = tmp_path / "obs"
    assert _ingest_cli(out, campaign=campaign, images=root) == 2
    err = capsys.readouterr().err
    assert err.startswith("allsky ingest: error: ") and err.count("\n") == 1, err
    assert match in err, err
    assert not out.exists()
    return err


def test_bad_input_missing_folder(tmp_path, capsys):
    root = _copy_pair(tmp_path)
    shutil.rmtree(root / "wahrsis4")
    _check_fails(tmp_path, capsys, root, "wahrsis4: folder of station 'wahrsis4' not found")


def test_bad_input_no_files(tmp_path, capsys):
    root = _copy_pair(tmp_path)
    for p in (root / "wahrsis3").iterdir():
        p.rename(p.with_suffix(".jpeg"))
    _check_fails(tmp_path, capsys, root, "no files match the patterns ['*-wahrsis3-*.jpg']")


def test_bad_input_exif_without_time(tmp_path, capsys):
    root = _copy_pair(tmp_path)
    p = root / "wahrsis4" / "2015-10-29-12-58-01-wahrsis4-med.jpg"
    Image.open(p).save(p)  # re-encoded without EXIF
    _check_fails(tmp_path, capsys, root, f"{p}: EXIF DateTimeOriginal missing")


def test_bad_input_filename_time(tmp_path, capsys, campaign_dict):
    import tomli_w

    root = _copy_pair(tmp_path)
    p = root / "wahrsis3" / "2015-10-29-12-58-01-wahrsis3-med.jpg"
    p.rename(root / "wahrsis3" / "noon-wahrsis3-med.jpg")
    campaign_dict["frames"]["time_source"] = "filename"
    camp = tmp_path / "c.toml"
    camp.write_text(tomli_w.dumps(campaign_dict))
    _check_fails(tmp_path, capsys, root, "noon-wahrsis3-med.jpg: file name 'noon-wahrsis3-med.jpg' does not contain "
                 "a time of the pattern '%Y-%m-%d-%H-%M-%S'", campaign=camp)


def test_bad_input_bracket_sizes(tmp_path, capsys):
    root = _copy_pair(tmp_path)
    p = root / "wahrsis3" / "2015-10-29-12-58-01-wahrsis3-high.jpg"
    img = Image.open(p)
    exif = img.info["exif"]
    img.resize((324, 216)).save(p, exif=exif, quality=92)
    _check_fails(tmp_path, capsys, root, "bracket members of different image sizes")


def test_bad_input_no_common_time(tmp_path, capsys, campaign_dict):
    import tomli_w

    root = _copy_pair(tmp_path)
    for p in (root / "wahrsis4").iterdir():
        p.rename(p.with_name(p.name.replace("12-58-01", "13-58-01")))
    campaign_dict["frames"]["time_source"] = "filename"
    camp = tmp_path / "c.toml"
    camp.write_text(tomli_w.dumps(campaign_dict))
    _check_fails(tmp_path, capsys, root, "frames.pair_tolerance_s: the stations have no common time", campaign=camp)


def test_bad_campaign_field_via_cli(tmp_path, capsys):
    camp = tmp_path / "c.toml"
    camp.write_text(CAMPAIGN.read_text().replace('fuse = "mertens"', 'fuse = "blend"'))
    err = _check_fails(tmp_path, capsys, SMALL, f"{camp}: invalid campaign: fuse = 'blend'", campaign=camp)
    assert "mertens" in err


def test_exposure_fusion_gives_the_same_image_every_time():
    # OpenCV's fusion on several threads differs by 1 DN from call to call; the ingest runs it on one
    import cv2

    ims = _bracket("wahrsis3")
    n = cv2.getNumThreads()
    first = fuse_mertens(ims, strip_rows=96, overlap_rows=48)
    for _ in range(4):
        assert np.array_equal(fuse_mertens(ims, strip_rows=96, overlap_rows=48), first)
    assert cv2.getNumThreads() == n
