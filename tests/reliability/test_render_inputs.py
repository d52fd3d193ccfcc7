"""Bad scenes and outputs for `allsky render`: exit 2 naming the field, before Mitsuba starts, nothing
written inside or outside --out, and a user's folder never replaced."""

from __future__ import annotations

import math

import pytest
import tomli_w

from rel_helpers import assert_bad_input, run_cli, tree


def _scene():
    from synth.scene import read_scene_dict

    d, _ = read_scene_dict("test_pair")
    return d


def _st(i, **kw):
    def edit(d):
        d["stations"][i].update(kw)
    return edit


def _cam(i, **kw):
    def edit(d):
        d["stations"][i].setdefault("camera", {}).update(kw)
    return edit


def _sen(i, **kw):
    def edit(d):
        d["stations"][i].setdefault("sensor", {}).update(kw)
    return edit


NAN, INF = math.nan, math.inf

SCENES = [
    ("station-dotdot", _st(0, name=".."), ["stations[0].name", "'..'"]),
    ("station-dot", _st(0, name="."), ["stations[0].name"]),
    ("station-inner-dot", _st(1, name="B.1"), ["stations[1].name", "B.1"]),
    ("station-slash", _st(1, name="a/b"), ["stations[1].name"]),
    ("station-hidden", _st(1, name=".B"), ["stations[1].name"]),
    ("station-space", _st(1, name="B 1"), ["stations[1].name"]),
    ("scene-dotdot", lambda d: d.update(name=".."), ["name", "'..'"]),
    ("scene-slash", lambda d: d.update(name="x/../y"), ["name"]),
    ("offset-nan", _cam(0, principal_offset_px=[NAN, 0.0]), ["stations[0].camera.principal_offset_px[0]", "finite"]),
    ("offset-inf", _cam(0, principal_offset_px=[0.0, INF]), ["principal_offset_px[1]", "finite"]),
    ("enu-nan", _st(1, enu_m=[NAN, 0.0, 2.0]), ["stations[1].enu_m[0]", "finite"]),
    ("heading-nan", _cam(1, heading_deg=NAN), ["stations[1].camera.heading_deg", "finite"]),
    ("tilt-azimuth-inf", _cam(1, tilt_azimuth_deg=INF), ["stations[1].camera.tilt_azimuth_deg"]),
    ("underground", _st(0, enu_m=[0.0, 0.0, -50.0]), ["stations[0]", "below the ground"]),
    ("exposure-huge", _sen(0, exposure_ev=-1e6), ["stations[0].sensor.exposure_ev"]),
    ("fov-500", _cam(0, fov_deg=500.0), ["fov_deg", "500"]),
    ("fov-word", _cam(0, fov_deg="wide"), ["stations[0].camera.fov_deg"]),
    ("projection-unknown", _cam(0, projection="fisheye9"), ["projection", "fisheye9"]),
    ("size-zero", lambda d: d.setdefault("render", {}).update(size=0), ["render.size"]),
    ("spp-zero", lambda d: d.setdefault("render", {}).update(spp=0), ["render.spp"]),
    ("unknown-key", lambda d: d.update(colour="blue"), ["colour", "unknown key"]),
    ("no-site", lambda d: d.pop("site"), ["site"]),
    ("utc-word", lambda d: d.update(time={"utc": "noon"}), ["time.utc"]),
    ("cloud-top-below-base", lambda d: d["clouds"][0].update(top_altitude_m=100.0), ["clouds[0]"]),
    ("wind-nan", lambda d: d.update(wind={"speed_mps": NAN, "direction_deg": 0.0}), ["wind.speed_mps"]),
]


def _write_scene(tmp_path, edit):
    d = _scene()
    edit(d)
    p = tmp_path / "scene.toml"
    p.write_text(tomli_w.dumps(d))
    return p


@pytest.mark.parametrize("edit, needles", [c[1:] for c in SCENES], ids=[c[0] for c in SCENES])
def test_render_bad_scene(tmp_path, edit, needles):
    scene = _write_scene(tmp_path, edit)
    work = tmp_path / "work"
    work.mkdir()
    rc, _, err = run_cli("render", scene, "--out", work / "out")
    assert_bad_input(rc, err, str(scene), *needles)
    assert tree(tmp_path) == ["scene.toml", "work"]  # nothing inside --out, nothing beside it


@pytest.mark.parametrize("text, needles", [
    (b"name = \"x\"\n[site\n", ["malformed TOML"]),
    (b"name = \"\xff\"\n", ["cannot read", "utf-8"]),
    (b"", ["name"]),
], ids=["malformed", "not-utf8", "empty"])
def test_render_unreadable_scene(tmp_path, text, needles):
    p = tmp_path / "s.toml"
    p.write_bytes(text)
    rc, _, err = run_cli("render", p, "--out", tmp_path / "out")
    assert rc == 2 and "Traceback" not in err
    low = err.lower()
    assert str(p) in err and all(n.lower() in low or n.lower().replace("malformed toml", "not a valid toml") in low
                                 for n in needles), err
    assert tree(tmp_path) == ["s.toml"]


@pytest.mark.parametrize("args, needles", [
    (["--size", "0"], ["render.size"]), (["--spp", "0"], ["render.spp"]), (["--size", "-5"], ["render.size"]),
    (["--spp", "70000"], ["render.spp"]), (["--seed", "-1"], ["render.seed"]),
], ids=["size-0", "spp-0", "size-negative", "spp-huge", "seed-negative"])
def test_render_bad_options(tmp_path, args, needles):
    rc, _, err = run_cli("render", "test_pair", *args, "--out", tmp_path / "o")
    assert_bad_input(rc, err, *needles)
    assert tree(tmp_path) == []


def test_render_unknown_scene_name(tmp_path):
    rc, _, err = run_cli("render", "no_such_scene", "--out", tmp_path / "o")
    assert_bad_input(rc, err, "no_such_scene", "built-in")
    assert tree(tmp_path) == []


@pytest.mark.parametrize("stations, needles", [("C", ["'C'"]), ("", ["stations"]), ("A,..", ["'..'"])])
def test_render_bad_station_selection(tmp_path, stations, needles):
    rc, _, err = run_cli("render", "test_pair", "--size", 32, "--spp", 1, "--stations", stations,
                         "--out", tmp_path / "o")
    assert_bad_input(rc, err, *needles)
    assert tree(tmp_path) == []


def test_a_users_folder_is_never_replaced(tmp_path):
    u = tmp_path / "u"
    u.mkdir()
    (u / "precious.txt").write_text("x")
    rc, _, err = run_cli("render", "test_pair", "--size", 32, "--spp", 1, "--out", u)
    assert_bad_input(rc, err, str(u), "--force")
    assert tree(tmp_path) == ["u", "u/precious.txt"]


@pytest.mark.parametrize("verb", ["render", "plan"])
def test_output_of_another_verb_is_refused(tmp_path, verb):
    from allsky_core.io import write_output_marker

    u = tmp_path / "u"
    u.mkdir()
    write_output_marker(u, "plan" if verb == "render" else "render")
    args = ["render", "test_pair", "--size", 32, "--spp", 1] if verb == "render" else ["plan", "--grid", 5]
    rc, _, err = run_cli(*args, "--out", u)
    assert_bad_input(rc, err, str(u), "output of `allsky")


def test_out_is_a_file(tmp_path):
    f = tmp_path / "f"
    f.write_text("keep")
    rc, _, err = run_cli("render", "test_pair", "--size", 32, "--spp", 1, "--out", f)
    assert_bad_input(rc, err, str(f), "not a directory")
    assert f.read_text() == "keep" and tree(tmp_path) == ["f"]


def test_out_below_a_file(tmp_path):
    f = tmp_path / "f"
    f.write_text("keep")
    rc, _, err = run_cli("render", "test_pair", "--size", 32, "--spp", 1, "--out", f / "sub")
    assert_bad_input(rc, err, "f")
    assert tree(tmp_path) == ["f"]


@pytest.mark.parametrize("out", [".", "..", "sub/../.."])
def test_out_is_the_working_directory_or_above(tmp_path, out):
    work = tmp_path / "w"
    work.mkdir()
    (work / "mine.txt").write_text("x")
    rc, _, err = run_cli("render", "test_pair", "--size", 32, "--spp", 1, "--out", out, cwd=work)
    assert_bad_input(rc, err, "current directory")
    assert tree(tmp_path) == ["w", "w/mine.txt"]


def test_render_too_large_for_memory(tmp_path, monkeypatch):
    monkeypatch.setenv("ALLSKY_MEMORY_LIMIT_BYTES", str(2**30))
    rc, _, err = run_cli("render", "test_pair", "--size", 16384, "--spp", 1, "--out", tmp_path / "o")
    assert_bad_input(rc, err, "16384 x 16384", "GiB", "--size")
    assert tree(tmp_path) == []


def test_concurrent_render_is_refused(tmp_path):
    from allsky_core.io import output_lock

    out = tmp_path / "o"
    with output_lock(out):
        rc, _, err = run_cli("render", "test_pair", "--size", 32, "--spp", 1, "--out", out)
    assert_bad_input(rc, err, str(out), "another allsky run")
    assert tree(tmp_path) == []


def test_render_replaces_its_own_output_and_cleans_leftovers(tmp_path):
    out = tmp_path / "o"
    rc, _, err = run_cli("render", "test_pair", "--size", 32, "--spp", 1, "--out", out)
    assert rc == 0, err
    (out / "A" / "extra.txt").write_text("from the previous render")
    (tmp_path / ".o.tmp-abcd1234").mkdir()  # what a killed render leaves
    (tmp_path / ".o.old-abcd1234").mkdir()
    rc, _, err = run_cli("render", "test_pair", "--size", 32, "--spp", 1, "--out", out)
    assert rc == 0, err
    assert not (out / "A" / "extra.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]
    # --force replaces a folder that is not a render
    u = tmp_path / "u"
    u.mkdir()
    (u / "x.txt").write_text("x")
    rc, _, err = run_cli("render", "test_pair", "--size", 32, "--spp", 1, "--out", u, "--force")
    assert rc == 0, err
    assert (u / "A" / "observation.json").is_file() and not (u / "x.txt").exists()


def test_black_frame_is_reported(tmp_path):
    scene = _write_scene(tmp_path, _sen(0, exposure_ev=-30.0))
    rc, _, err = run_cli("render", scene, "--size", 32, "--spp", 1, "--stations", "A", "--out", tmp_path / "o")
    assert rc == 0, err
    assert "warning" in err and "station 'A'" in err and "black" in err
