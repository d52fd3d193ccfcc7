"""The campaign file: the shipped one validates; each bad field gives a message naming it."""

import copy

import pytest

from allsky_core.campaign.schema import CampaignError, load_campaign, parse_time_zone
from wahrsis_data import CAMPAIGN, campaign_dict  # noqa: F401 (fixtures)


def test_shipped_campaign_validates():
    camp, path = load_campaign(CAMPAIGN)
    assert path == CAMPAIGN and camp.name == "wahrsis"
    assert [s.name for s in camp.stations] == ["wahrsis3", "wahrsis4"]
    assert camp.stations[1].offset.from_ == "wahrsis3" and camp.stations[0].mount is None
    assert camp.fuse == "mertens" and camp.wind is None
    assert camp.estimate.defaults() == {"pair_heading": True}
    assert load_campaign("wahrsis")[0] == camp  # the built-in name


def _set(d, path, value):
    keys = path.split(".")
    for k in keys[:-1]:
        d = d[int(k)] if k.isdigit() else d.setdefault(k, {})
    last = keys[-1]
    if value is _DEL:
        del d[last]
    else:
        d[last] = value


_DEL = object()

BAD = [
    # (field path to set, value, text expected in the message)
    ("name", "../up", "name = '../up': expected a path-safe name"),
    ("stations.0.name", "..", "stations[0].name = '..': expected a path-safe name"),
    ("stations.1.name", "a/b", "stations[1].name = 'a/b'"),
    ("stations.0.name", ".hidden", "stations[0].name = '.hidden'"),
    ("time_zone", "Mars/Olympus", "time_zone = 'Mars/Olympus': unknown time zone"),
    ("time_zone", "UTC+25:00", "time_zone = 'UTC+25:00': UTC offset"),
    ("fuse", "average", "fuse = 'average'"),
    ("default_exposure", "medium", "default_exposure"),
    ("default_exposure", -1, "default_exposure = -1"),
    ("stations.0.lens.projection", "fisheye", "stations[0].lens.projection = 'fisheye': unknown projection"),
    ("stations.0.lens.fov_deg", -10.0, "stations[0].lens.fov_deg = -10.0"),
    ("stations.0.latitude_deg", 91.0, "stations[0].latitude_deg = 91.0"),
    ("stations.0.latitude_deg", _DEL, "stations[0]: position incomplete: latitude_deg missing"),
    ("stations.1.offset.from", "wahrsis9", "stations[1].offset.from: no station named 'wahrsis9'"),
    ("stations.1.offset.from", "wahrsis4", "offset.from names the station itself"),
    ("stations.1.latitude_deg", 1.3, "either latitude_deg/longitude_deg/altitude_m or an offset"),
    ("stations.0.colour", "red", "stations[0].colour: unknown key"),
    ("stations.0.mount", {"heading_deg": 10.0}, "stations[0].mount.heading_sigma_deg: required field is missing"),
    ("stations.0.mount", {"heading_deg": 10.0, "heading_sigma_deg": -1.0},
     "stations[0].mount.heading_sigma_deg = -1.0"),
    ("stations.0.mount", {"heading_deg": 0.0, "heading_sigma_deg": 2.0, "tilt_deg": 95.0},
     "stations[0].mount.tilt_deg = 95.0"),
    ("frames.time_source", "gps", "frames.time_source = 'gps'"),
    ("frames.filename_time", "%H-%M", "frames.filename_time = '%H-%M': strptime pattern '%H-%M' lacks %Y, %m, %d"),
    ("frames.bracket_tolerance_s", -1.0, "frames.bracket_tolerance_s = -1.0"),
    ("frames.pair_tolerance_s", float("nan"), "frames.pair_tolerance_s = nan"),
    ("stations.0.patterns", [], "stations[0].patterns"),
    ("stations.0.patterns", ["../*.jpg"], "pattern '../*.jpg' must be a glob relative to the station folder"),
    ("stations.0.folder", _DEL, "stations[0].folder: required field is missing"),
    ("stations", [], "stations"),
    ("wind", {"speed_mps": 5.0}, "wind.direction_deg: required field is missing"),
    ("wind", {"speed_mps": 5.0, "direction_deg": 400.0}, "wind.direction_deg = 400.0"),
    ("jpeg_quality", 50, "jpeg_quality = 50"),
    ("fused_format", "gif", "fused_format = 'gif'"),
    ("exposure", 1, "exposure: unknown key"),
    ("estimate", {"pair_heading": "yes"}, "estimate.pair_heading = 'yes'"),
    ("estimate", {"segmentation": "hyta"}, "estimate.segmentation: unknown key"),
]


@pytest.mark.parametrize("field,value,expected", BAD, ids=[f"{b[0]}={b[1]!r}" for b in BAD])
def test_bad_field_is_named(campaign_dict, field, value, expected):
    d = copy.deepcopy(campaign_dict)
    _set(d, field, value)
    with pytest.raises(CampaignError) as info:
        load_campaign(d)
    msg = str(info.value)
    assert expected in msg, msg
    assert msg.startswith("campaign dict: invalid campaign: ")
    assert "\n" not in msg


def test_message_names_the_file(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text(CAMPAIGN.read_text().replace('time_zone = "UTC+08:00"', 'time_zone = "Nowhere/Land"'))
    with pytest.raises(CampaignError, match=rf"^{tmp_path}/c.toml: invalid campaign: time_zone = 'Nowhere/Land'"):
        load_campaign(p)


def test_bad_toml_and_missing_file(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("name = [")
    with pytest.raises(CampaignError, match="c.toml: not a valid TOML file"):
        load_campaign(p)
    with pytest.raises(CampaignError, match="campaign file not found"):
        load_campaign(tmp_path / "none.toml")


def test_offset_cycle(campaign_dict):
    d = campaign_dict
    d["stations"][0].pop("latitude_deg"), d["stations"][0].pop("longitude_deg"), d["stations"][0].pop("altitude_m")
    d["stations"][0]["offset"] = {"from": "wahrsis4", "north_m": 1.0}
    with pytest.raises(CampaignError, match="offsets form a cycle"):
        load_campaign(d)


@pytest.mark.parametrize("text,hours", [("UTC", 0), ("UTC+08:00", 8), ("+0800", 8), ("UTC-05:30", -5.5),
                                        ("GMT+8", 8), ("Asia/Singapore", 8)])
def test_time_zones(text, hours):
    import datetime as dt

    tz = parse_time_zone(text)
    off = dt.datetime(2015, 10, 29, 12, tzinfo=tz).utcoffset().total_seconds() / 3600
    assert off == hours
