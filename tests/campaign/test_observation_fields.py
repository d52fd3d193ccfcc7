"""The observation loader's optional fields: mount, camera, brackets on demand, obstacle mask, 16-bit images."""

import json

import cv2
import numpy as np
import pytest
from PIL import Image

from allsky_core.errors import InputError
from allsky_core.pipeline import load_observation
from allsky_core.pipeline.observation import read_image_uint8, scale_to_uint8


def test_scale_to_uint8_uses_the_whole_range():
    x = np.array([0, 255, 257, 32767, 32896, 65280, 65535], np.uint16)
    assert scale_to_uint8(x).tolist() == [0, 1, 1, 127, 128, 254, 255]  # the high byte would give 0 for 255
    u8 = np.arange(256, dtype=np.uint8)
    assert scale_to_uint8(u8) is u8
    with pytest.raises(InputError, match="8- or 16-bit"):
        scale_to_uint8(np.zeros(3, np.float32))


@pytest.mark.parametrize("suffix", [".png", ".tif"])
def test_16bit_rgb_read_scaled(tmp_path, suffix):
    rgb = np.zeros((6, 9, 3), np.uint16)
    rgb[..., 0] = 65535
    rgb[..., 1] = 255  # 0.4 % of full scale: 1 DN, not 0
    rgb[..., 2] = 32896
    p = tmp_path / f"a{suffix}"
    assert cv2.imwrite(str(p), rgb[..., ::-1])
    img = read_image_uint8(p)
    assert img.dtype == np.uint8 and img.shape == (6, 9, 3)
    assert img[0, 0].tolist() == [255, 1, 128]


def test_16bit_grey_png_is_refused(tmp_path):
    """Grey frames are refused at any depth, as 8-bit grey is by allsky_core.io.read_image."""
    from allsky_core.errors import InputError

    p = tmp_path / "g.png"
    assert cv2.imwrite(str(p), np.full((4, 5), 65535, np.uint16))
    with pytest.raises(InputError, match="grey"):
        read_image_uint8(p)


def test_8bit_tiff_as_today(tmp_path):
    arr = np.random.default_rng(1).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    Image.fromarray(arr).save(tmp_path / "a.tif")
    assert np.array_equal(read_image_uint8(tmp_path / "a.tif"), arr)


def _station(tmp_path, **extra):
    d = tmp_path / "obs" / "S1"
    d.mkdir(parents=True)
    big = np.random.default_rng(2).integers(0, 65536, (30, 40, 3), dtype=np.uint16)
    cv2.imwrite(str(d / "f0.png"), big[..., ::-1])
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    for k, t in (("lo", 0.001), ("hi", 0.004)):
        Image.fromarray(np.full((30, 40, 3), 40 if k == "lo" else 200, np.uint8)).save(outside / f"{k}.jpg")
    mask = np.zeros((30, 40), np.uint8)
    mask[25:] = 255
    Image.fromarray(mask).save(d / "obstacle_mask.png")
    doc = {
        "format": "allsky-observation/1", "station": "S1", "campaign": "c1",
        "position": {"latitude_deg": 1.0, "longitude_deg": 2.0, "altitude_m": 3.0},
        "lens": {"projection": "equisolid", "fov_deg": 180.0, "width": 40, "height": 30},
        "mount": {"heading_deg": 120.0, "heading_sigma_deg": 5.0, "tilt_deg": 1.0, "tilt_azimuth_deg": 30.0,
                  "tilt_sigma_deg": 0.5},
        "camera": {"make": "Canon", "model": "EOS"},
        "obstacle_mask": "obstacle_mask.png",
        "frames": [{"utc": "2015-10-29T04:58:01Z", "local_time": "2015-10-29T12:58:01+08:00", "image": "f0.png",
                    "brackets": [{"image": str(outside / "hi.jpg"), "exposure_s": 0.004, "label": "high"},
                                 {"image": str(outside / "lo.jpg"), "exposure_s": 0.001, "label": "low"}]}],
    }
    doc.update(extra)
    (d / "observation.json").write_text(json.dumps(doc))
    return tmp_path / "obs", big


def test_optional_fields(tmp_path):
    root, big = _station(tmp_path)
    s = load_observation(root).station("S1")
    assert s.mount == {"heading_deg": 120.0, "heading_sigma_deg": 5.0, "tilt_deg": 1.0, "tilt_azimuth_deg": 30.0,
                       "tilt_sigma_deg": 0.5}
    assert s.camera == {"make": "Canon", "model": "EOS"} and s.campaign == "c1"
    f = s.frames[0]
    assert np.array_equal(f.image, scale_to_uint8(big))  # 16-bit PNG scaled at the loader
    assert f.local_time == "2015-10-29T12:58:01+08:00" and f.exposure_s is None
    assert [(m.label, m.exposure_s) for m in f.brackets] == [("low", 0.001), ("high", 0.004)]
    members = f.load_brackets()
    assert [t for _, t in members] == [0.001, 0.004] and members[1][0].mean() > 150
    mask = s.load_obstacle_mask()
    assert mask.dtype == bool and mask.shape == (30, 40) and mask[25:].all() and not mask[:25].any()


def test_renders_keep_their_defaults(tmp_path):
    root, _ = _station(tmp_path, mount=None)
    doc = json.loads((root / "S1" / "observation.json").read_text())
    for k in ("camera", "obstacle_mask", "campaign"):
        doc.pop(k)
    doc["frames"][0].pop("brackets")
    (root / "S1" / "observation.json").write_text(json.dumps(doc))
    s = load_observation(root).station("S1")
    assert s.mount is None and s.camera is None and s.obstacle_mask_name is None and s.load_obstacle_mask() is None
    assert s.frames[0].brackets == () and s.frames[0].load_brackets() == []


@pytest.mark.parametrize("field,value,match", [
    ("mount", {"heading_deg": 1.0}, "mount.heading_sigma_deg: required field is missing"),
    ("mount", "north", "mount: \'north\': expected an object"),
    ("camera", "Canon", "camera: \'Canon\': expected an object"),
    ("obstacle_mask", "../x.png", "obstacle_mask: \'../x.png\': expected a file name inside the station folder"),
])
def test_bad_optional_fields(tmp_path, field, value, match):
    root, _ = _station(tmp_path, **{field: value})
    with pytest.raises(InputError, match=match):
        load_observation(root)


def test_bad_bracket_member(tmp_path):
    root, _ = _station(tmp_path)
    p = root / "S1" / "observation.json"
    doc = json.loads(p.read_text())
    doc["frames"][0]["brackets"][0]["exposure_s"] = -1
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"frames\[0\].brackets\[0\].exposure_s: -1: expected greater than 0"):
        load_observation(root)
    doc["frames"][0]["brackets"][0] = {"image": "/data/truth/x.jpg", "exposure_s": 0.1}
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="truth/"):
        load_observation(root)
