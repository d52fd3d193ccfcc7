"""Finding, timing (EXIF and file names, time zones), grouping brackets, pairing stations, positions."""

import datetime as dt
import pathlib
import shutil

import numpy as np
import pytest

from allsky_core.campaign.frames import (
    SourceFile,
    default_member,
    filename_time,
    group_brackets,
    pair_frames,
    scan_station,
)
from allsky_core.campaign.schema import CampaignError, load_campaign
from wahrsis_data import wahrsis_root, campaign_dict, small_root  # noqa: F401 (fixtures)

UTC = dt.timezone.utc
PAIR_UTC = dt.datetime(2015, 10, 29, 4, 58, 1, tzinfo=UTC)


def _frames(campaign_dict, root, **top):
    campaign_dict.update(top)
    camp, _ = load_campaign(campaign_dict)
    return camp, {s.name: group_brackets(scan_station(camp, s, root), camp.frames.bracket_tolerance_s)
                  for s in camp.stations}


@pytest.mark.parametrize("tz", ["UTC+08:00", "Asia/Singapore", "+0800"])
def test_exif_time_in_local_zone(campaign_dict, tz):
    camp, frames = _frames(campaign_dict, wahrsis_root(), time_zone=tz)
    for name in ("wahrsis3", "wahrsis4"):
        (fr,) = frames[name]
        assert fr.utc.replace(microsecond=0) == PAIR_UTC  # 12:58:01 local, UTC+8 (SubSecTimeOriginal kept)
        assert fr.local_time.utcoffset() == dt.timedelta(hours=8)
        assert [m.path.name.split("-")[-1] for m in fr.members] == ["low.jpg", "med.jpg", "high.jpg"]
        assert fr.labels == ("low", "med", "high")
    assert [m.exposure_s for m in frames["wahrsis3"][0].members] == [1 / 2000, 1 / 500, 1 / 125]
    assert [m.exposure_s for m in frames["wahrsis4"][0].members] == pytest.approx([1 / 1250, 1 / 320, 1 / 80])


def test_exif_time_utc_zone_is_not_shifted(campaign_dict):
    _, frames = _frames(campaign_dict, wahrsis_root(), time_zone="UTC")
    assert frames["wahrsis3"][0].utc.replace(microsecond=0) == PAIR_UTC + dt.timedelta(hours=8)


def test_filename_time(campaign_dict, small_root):
    campaign_dict["frames"]["time_source"] = "filename"
    _, frames = _frames(campaign_dict, small_root)
    for name in ("wahrsis3", "wahrsis4"):
        (fr,) = frames[name]
        assert fr.utc == PAIR_UTC and len(fr.members) == 3
        assert fr.labels == ("low", "med", "high")  # still ordered by EXIF exposure time


def test_filename_time_pattern_anywhere():
    assert filename_time("cam1_20240101T120000_hi.png", "%Y%m%dT%H%M%S") == dt.datetime(2024, 1, 1, 12)
    with pytest.raises(ValueError, match="does not contain a time"):
        filename_time("sky.jpg", "%Y-%m-%d-%H-%M-%S")


def _sf(name, t, exposure, station="A", size=(10, 8)):
    utc = PAIR_UTC + dt.timedelta(seconds=t)
    return SourceFile(pathlib.Path(f"/x/{name}"), name, station, utc, utc, exposure, size[0], size[1])


def test_group_brackets_by_time():
    files = [_sf("a", 0.0, 0.004), _sf("b", 0.5, 0.001), _sf("c", 1.2, 0.016),  # one bracket
             _sf("d", 10.0, 0.001), _sf("e", 10.3, 0.004),                      # a two-member one
             _sf("f", 30.0, None)]                                               # a single file
    frames = group_brackets(files, 2.0)
    assert [len(f.members) for f in frames] == [3, 2, 1]
    assert [m.relative for m in frames[0].members] == ["b", "a", "c"]  # by exposure
    assert frames[1].labels == ("low", "high") and frames[2].labels == (None,)
    assert frames[0].utc == PAIR_UTC
    assert default_member(frames[0], "med") == 1 and default_member(frames[0], "high") == 2
    assert default_member(frames[0], 0) == 0 and default_member(frames[2], "med") == 0
    with pytest.raises(CampaignError, match="no middle one"):
        default_member(frames[1], "med")
    with pytest.raises(CampaignError, match="only 2 bracket members"):
        default_member(frames[1], 5)


def test_bracket_errors():
    with pytest.raises(CampaignError, match="EXIF ExposureTime missing"):
        group_brackets([_sf("a", 0, 0.001), _sf("b", 1, None)], 2.0)
    with pytest.raises(CampaignError, match="same exposure time"):
        group_brackets([_sf("a", 0, 0.001), _sf("b", 1, 0.001)], 2.0)
    with pytest.raises(CampaignError, match="different image sizes"):
        group_brackets([_sf("a", 0, 0.001), _sf("b", 1, 0.002, size=(20, 16))], 2.0)


def test_pairing():
    a = group_brackets([_sf(f"a{i}", t, None, "A") for i, t in enumerate([0, 60, 120, 180])], 2.0)
    b = group_brackets([_sf(f"b{i}", t, None, "B") for i, t in enumerate([1.5, 61, 150, 181, 300])], 2.0)
    sets, dropped = pair_frames({"A": a, "B": b}, ["A", "B"], 5.0)
    assert [(s["A"].members[0].relative, s["B"].members[0].relative) for s in sets] == [
        ("a0", "b0"), ("a1", "b1"), ("a3", "b3")]
    assert [f.members[0].relative for f in dropped["A"]] == ["a2"]
    assert [f.members[0].relative for f in dropped["B"]] == ["b2", "b4"]
    far = group_brackets([_sf("c", 3600, None, "C")], 2.0)
    with pytest.raises(CampaignError, match="no common time within 5 s"):
        pair_frames({"A": a, "C": far}, ["A", "C"], 5.0)


def test_offset_position_round_trips(campaign_dict):
    import pymap3d

    camp, _ = load_campaign(campaign_dict)
    pos = camp.positions()
    lat3, lon3, h3 = pos["wahrsis3"]
    lat4, lon4, h4 = pos["wahrsis4"]
    assert (lat3, lon3, h3) == pytest.approx((1 + 20 / 60 + 35 / 3600, 103 + 40 / 60 + 49.9 / 3600, 59.0))
    e, n, u = pymap3d.geodetic2enu(lat4, lon4, h4, lat3, lon3, h3)
    assert (e, n, u) == pytest.approx((-2.334, 101.373, -8.04), abs=1e-6)
    assert (lat4 - lat3) * 110_574 == pytest.approx(101.4, abs=0.5)  # m per degree of latitude at 1 deg N
    assert (lon4 - lon3) * 111_300 == pytest.approx(-2.3, abs=0.1)
    assert h4 - h3 == pytest.approx(-8.04, abs=1e-3)


def test_chained_offsets(campaign_dict):
    import pymap3d

    campaign_dict["stations"].append({"name": "w5", "folder": "wahrsis4", "lens": {"projection": "equisolid",
                                      "fov_deg": 180.0}, "offset": {"from": "wahrsis4", "east_m": 50.0}})
    pos = load_campaign(campaign_dict)[0].positions()
    e, n, u = pymap3d.geodetic2enu(*pos["w5"], *pos["wahrsis3"])
    assert (e, n, u) == pytest.approx((47.666, 101.373, -8.04), abs=1e-3)


def test_scan_errors(campaign_dict, small_root, tmp_path):
    camp, _ = load_campaign(campaign_dict)
    st = camp.stations[0]
    with pytest.raises(CampaignError, match=r"nope: folder of station 'wahrsis3' not found"):
        scan_station(camp, st.model_copy(update={"folder": "nope"}), small_root)
    with pytest.raises(CampaignError, match=r"no files match the patterns \['\*.png'\]"):
        scan_station(camp, st.model_copy(update={"patterns": ["*.png"]}), small_root)
    (tmp_path / "wahrsis3").mkdir()
    from PIL import Image

    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "wahrsis3" / "x-wahrsis3-a.jpg")
    with pytest.raises(CampaignError, match=r"x-wahrsis3-a.jpg: EXIF DateTimeOriginal missing"):
        scan_station(camp, st, tmp_path)
    d = campaign_dict
    d["frames"]["time_source"] = "filename"
    camp2, _ = load_campaign(d)
    with pytest.raises(CampaignError, match=r"x-wahrsis3-a.jpg: file name .* does not contain a time"):
        scan_station(camp2, camp2.stations[0], tmp_path)
    shutil.rmtree(tmp_path / "wahrsis3")
