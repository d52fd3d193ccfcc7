"""Bad observation.json files and images: `allsky estimate` and `allsky calibrate` exit 2 naming the file
and field, before any estimator runs, and write nothing."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rel_helpers import assert_bad_input, run_cli, tree


def _set(path, value):
    def edit(doc):
        cur = doc
        for k in path[:-1]:
            cur = cur[k]
        cur[path[-1]] = value
    return edit


def _del(path):
    def edit(doc):
        cur = doc
        for k in path[:-1]:
            cur = cur[k]
        del cur[path[-1]]
    return edit


# (id, edit of the parsed document or raw bytes, words the message must hold)
CASES = [
    ("lens-string", _set(["lens"], "x"), ["lens"]),
    ("no-wind-speed", lambda d: d.update(wind={"direction_deg": 270.0}), ["wind.speed_mps"]),
    ("fov-word", _set(["lens", "fov_deg"], "wide"), ["lens.fov_deg", "'wide'"]),
    ("no-latitude", _del(["position", "latitude_deg"]), ["position.latitude_deg"]),
    ("projection-unknown", _set(["lens", "projection"], "fisheye9"), ["lens.projection", "fisheye9"]),
    ("fov-negative", _set(["lens", "fov_deg"], -10.0), ["fov_deg", "-10"]),
    ("fov-500", _set(["lens", "fov_deg"], 500.0), ["fov_deg", "500"]),
    ("fov-orthographic-wide", lambda d: d["lens"].update(projection="orthographic", fov_deg=190.0),
     ["fov_deg", "orthographic"]),
    ("utc-word", _set(["frames", 0, "utc"], "yesterday"), ["frames[0].utc", "yesterday"]),
    ("utc-number", _set(["frames", 0, "utc"], 12), ["frames[0].utc"]),
    ("width-mismatch", _set(["lens", "width"], 999), ["lens.width", "999"]),
    ("height-string", _set(["lens", "height"], "32"), ["lens.height"]),
    ("width-zero", _set(["lens", "width"], 0), ["lens.width"]),
    ("latitude-91", _set(["position", "latitude_deg"], 91.0), ["position.latitude_deg", "91"]),
    ("longitude-word", _set(["position", "longitude_deg"], "east"), ["position.longitude_deg"]),
    ("altitude-null", _set(["position", "altitude_m"], None), ["position.altitude_m"]),
    ("position-list", _set(["position"], [1, 2, 3]), ["position"]),
    ("frames-empty", _set(["frames"], []), ["frames"]),
    ("frames-missing", _del(["frames"]), ["frames"]),
    ("frame-string", _set(["frames", 0], "frame_000.png"), ["frames[0]"]),
    ("image-parent", _set(["frames", 0, "image"], "../../etc/passwd"), ["frames[0].image"]),
    ("image-truth", _set(["frames", 0, "image"], "truth/frame_000.npz"), ["frames[0].image", "truth"]),
    # An absolute path is allowed (an ingest references the campaign's originals), but never into truth/.
    ("image-absolute-truth", _set(["frames", 0, "image"], "/data/A/truth/frame_000.npz"), ["frames[0].image"]),
    ("image-number", _set(["frames", 0, "image"], 5), ["frames[0].image"]),
    ("image-missing", _set(["frames", 0, "image"], "missing.png"), ["missing.png"]),
    ("format-other", _set(["format"], "other/1"), ["format", "other/1"]),
    ("top-level-list", lambda d: [d], ["observation.json"]),
    ("unknown-key", lambda d: d.update(lense={}), ["lense", "unknown key"]),
    ("wind-direction-word", _set(["wind"], {"speed_mps": 3.0, "direction_deg": "W"}), ["wind.direction_deg"]),
    ("wind-speed-negative", _set(["wind"], {"speed_mps": -3.0, "direction_deg": 10.0}), ["wind.speed_mps"]),
    ("mount-tilt-120", _set(["mount"], {"tilt_deg": 120.0}), ["mount.tilt_deg", "120"]),
    ("mount-sigma-negative", _set(["mount"], {"heading_sigma_deg": -1.0}), ["mount.heading_sigma_deg"]),
    ("mount-string", _set(["mount"], "level"), ["mount"]),
    ("mount-unknown", _set(["mount"], {"heading": 1.0}), ["mount.heading"]),
    ("camera-make-number", _set(["camera"], {"make": 3}), ["camera.make"]),
    ("exposure-zero", _set(["frames", 0, "exposure_s"], 0.0), ["frames[0].exposure_s"]),
    ("bracket-no-exposure", _set(["frames", 0, "brackets"], [{"image": "x.png"}]), ["frames[0].brackets[0].exposure_s"]),
    ("bracket-parent", _set(["frames", 0, "brackets"], [{"image": "../x.png", "exposure_s": 0.01}]),
     ["frames[0].brackets[0].image"]),
    ("local-time-word", _set(["frames", 0, "local_time"], "noon"), ["frames[0].local_time"]),
    ("obstacle-mask-parent", _set(["obstacle_mask"], "../mask.png"), ["obstacle_mask"]),
    ("campaign-number", _set(["campaign"], 7), ["campaign"]),
    ("station-empty", _set(["station"], ""), ["station"]),
    ("truncated", b'{"format": "allsky-observation/1", "lens": {', ["malformed JSON", "line 1"]),
    ("empty-file", b"", ["malformed JSON"]),
    ("not-utf8", b'{"format": "allsky-observation/1", "scene": "\xff\xfe"}', ["UTF-8"]),
    ("nan-literal", b'{"format": "allsky-observation/1", "position": {"latitude_deg": NaN}}', ["NaN"]),
]


def _write(station_dir, edit):
    path = station_dir / "observation.json"
    if isinstance(edit, bytes):
        path.write_bytes(edit)
        return
    doc = json.loads(path.read_text())
    res = edit(doc)
    path.write_text(json.dumps(res if res is not None else doc))


@pytest.mark.parametrize("edit, needles", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_estimate_bad_observation(pair, edit, needles):
    (pair / "estimates.json").unlink()
    _write(pair / "B", edit)
    before = tree(pair)
    rc, _, err = run_cli("estimate", pair)
    assert_bad_input(rc, err, str(pair / "B"), *needles)
    assert tree(pair) == before  # no estimates.json, no temporary, no lock left


CALIBRATE = ["lens-string", "fov-word", "no-latitude", "projection-unknown", "width-mismatch", "utc-word",
             "image-parent", "image-missing", "truncated", "not-utf8", "frames-empty", "fov-500"]


@pytest.mark.parametrize("case", CALIBRATE)
def test_calibrate_bad_observation(pair, case):
    _, edit, needles = next(c for c in CASES if c[0] == case)
    _write(pair / "B", edit)
    before = tree(pair)
    rc, _, err = run_cli("calibrate", pair)
    assert_bad_input(rc, err, *needles)
    assert tree(pair) == before  # neither A's nor B's calibration.json


def _png16(path, shape=(32, 32, 3)):
    import cv2

    cv2.imwrite(str(path), np.full(shape, 40000, np.uint16))


def test_16bit_rgb_frame_is_scaled_not_cut(pair):
    """A 16-bit RGB PNG is read as round(x * 255 / 65535) at one boundary (docs/formats.md), not refused."""
    from allsky_core.pipeline.observation import load_observation

    import cv2

    img = pair / "A" / "frame_000.png"
    shape = cv2.imread(str(img)).shape
    cv2.imwrite(str(img), np.full(shape, 40000, np.uint16))
    obs = load_observation(pair)
    a = next(s for s in obs.stations if s.name == "A").frames[0].image
    assert a.dtype == np.uint8 and np.all(a == round(40000 * 255 / 65535))


@pytest.mark.parametrize("kind", ["grey16", "garbage", "empty", "directory"])
def test_estimate_bad_image(pair, kind):
    (pair / "estimates.json").unlink()
    img = pair / "A" / "frame_000.png"
    if kind == "rgb16":
        _png16(img)
    elif kind == "grey16":
        _png16(img, (32, 32))
    elif kind == "garbage":
        img.write_bytes(b"\x89PNG not really")
    elif kind == "empty":
        img.write_bytes(b"")
    else:
        img.unlink()
        img.mkdir()
    before = tree(pair)
    rc, _, err = run_cli("estimate", pair)
    assert_bad_input(rc, err, "frame_000.png")
    if kind.endswith("16"):
        assert "16" in err
    assert tree(pair) == before


def test_new_optional_fields_are_accepted(pair):
    from allsky_core.pipeline.observation import load_observation

    path = pair / "A" / "observation.json"
    doc = json.loads(path.read_text())
    doc.update(mount={"heading_deg": 1.0, "heading_sigma_deg": 1.0, "tilt_deg": 0.5, "tilt_azimuth_deg": 10.0,
                      "tilt_sigma_deg": 0.3},
               camera={"make": "Acme", "model": "Sky 1"}, obstacle_mask="mask.png", campaign="c1")
    doc["frames"][0].update(exposure_s=0.001, local_time="2026-06-21T12:00:00+01:00",
                            brackets=[{"image": "frame_000.png", "exposure_s": 0.001, "label": "mid"}])
    path.write_text(json.dumps(doc))
    obs = load_observation(pair)
    assert [s.name for s in obs.stations] == ["A", "B"]
    doc["mount"] = None
    path.write_text(json.dumps(doc))
    load_observation(pair)


def test_no_estimator_succeeds_exits_non_zero(pair, monkeypatch):
    import allsky_core.pipeline.estimate as est
    from allsky_core.pipeline.records import failed

    def nothing(obs, options=None, artifacts=None, **_):
        return {"format": "allsky-estimates/1", "records": [failed("cloud_base", "x", "A", "nothing found")]}

    monkeypatch.setattr(est, "estimate_scene", nothing)
    rc, _, err = run_cli("estimate", pair)
    assert_bad_input(rc, err, "no estimator succeeded", "nothing found")


def test_partial_success_exits_3(pair, monkeypatch):
    import allsky_core.pipeline.estimate as est
    from allsky_core.pipeline.records import failed, record

    def half(obs, options=None, artifacts=None, **_):
        return {"format": "allsky-estimates/1",
                "records": [record("cloudiness", "hyta", "cloud_fraction", "A", 0.2, 0.01),
                            failed("cloudiness", "hyta", "B", RuntimeError("broken"))]}

    monkeypatch.setattr(est, "estimate_scene", half)
    rc, _, err = run_cli("estimate", pair)
    assert rc == 3 and "partial" in err and "B" in err
