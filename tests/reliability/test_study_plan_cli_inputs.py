"""Bad study files, bad `allsky plan` options and the CLI's error mapping: exit 2 (bad input) or 1 (internal
error, with a hint), one line naming the fault, nothing written."""

from __future__ import annotations

import pytest

from rel_helpers import assert_bad_input, run_cli, tree

BASE = """
name = "tiny"
scene = "test_pair"
[render]
size = 32
spp = 1
[factors]
cloud_base_m = [1000]
"""

STUDIES = [
    ("cloud-base-word", BASE.replace("cloud_base_m = [1000]", 'cloud_base_m = ["high"]'),
     ["factors.cloud_base_m[0]", "'high'", "number"]),
    ("size-word", BASE + 'size = ["big"]\n', ["factors.size[0]", "'big'", "integer"]),
    ("size-float", BASE + "size = [32.5]\n", ["factors.size[0]", "integer"]),
    ("fov-500", BASE + "fov_deg = [500]\n", ["fov_deg", "500"]),
    ("fov-250", BASE + "fov_deg = [250.0]\n", ["fov_deg", "250"]),
    ("baseline-negative", BASE + "baseline_m = [-500]\n", ["factors.baseline_m[0]", "-500"]),
    ("baseline-zero", BASE + "baseline_m = [0]\n", ["factors.baseline_m[0]"]),
    ("tilt-100", BASE + "tilt_deg = [100]\n", ["factors.tilt_deg[0]", "100"]),
    ("spp-zero", BASE + "spp = [0]\n", ["factors.spp[0]"]),
    ("seed-negative", BASE + "seed = [-1]\n", ["factors.seed[0]"]),
    ("representation-word", BASE + 'representation = ["smoke"]\n', ["factors.representation[0]", "smoke"]),
    ("projection-unknown", BASE + 'projection = ["fisheye9"]\n', ["factors.projection[0]", "fisheye9"]),
    ("noise-bool", BASE + "noise = [true]\n", ["factors.noise[0]"]),
    ("render-size-zero", BASE.replace("size = 32", "size = 0"), ["render.size"]),
    ("fixed-through-value", BASE + '[fixed]\n"name.x.y" = 1\n', ["name.x.y", "not a table"]),
    ("fixed-bad-index", BASE + '[fixed]\n"stations.x.camera.fov_deg" = 1\n', ["stations.x.camera.fov_deg", "index"]),
    ("fixed-bad-value", BASE + '[fixed]\n"stations.0.camera.fov_deg" = "wide"\n', ["stations[0].camera.fov_deg"]),
    ("fixed-empty-key", BASE + '[fixed]\n"" = 1\n', ["dotted path"]),
    ("name-dotdot", BASE.replace('name = "tiny"', 'name = ".."'), ["name", "'..'"]),
    ("name-slash", BASE.replace('name = "tiny"', 'name = "a/b"'), ["name", "a/b"]),
    ("unknown-factor", BASE + "colour = [1]\n", ["unknown factor", "colour"]),
    ("empty-range", BASE + "heading_deg = []\n", ["heading_deg", "empty"]),
    ("malformed", BASE + "[factors\n", ["malformed TOML"]),
    ("unknown-top-key", BASE.replace('scene = "test_pair"', 'scene = "test_pair"\ncolour = 1'), ["colour"]),
    ("unknown-scene", BASE.replace('"test_pair"', '"no_such_scene"'), ["no_such_scene"]),
    ("estimate-unknown", BASE + "[estimate]\nmethod = \"magic\"\n", ["method"]),
]


@pytest.mark.parametrize("text, needles", [c[1:] for c in STUDIES], ids=[c[0] for c in STUDIES])
def test_study_bad_file(tmp_path, text, needles):
    p = tmp_path / "s.toml"
    p.write_text(text)
    rc, _, err = run_cli("study", p, "--out", tmp_path / "out", "--workers", 0, "--no-progress")
    assert_bad_input(rc, err, str(p), *needles)
    assert tree(tmp_path) == ["s.toml"]


def test_study_not_utf8(tmp_path):
    p = tmp_path / "s.toml"
    p.write_bytes(b'name = "\xff"\n')
    rc, _, err = run_cli("study", p, "--out", tmp_path / "out", "--workers", 0)
    assert_bad_input(rc, err, str(p), "UTF-8")
    assert tree(tmp_path) == ["s.toml"]


@pytest.mark.parametrize("args, needles", [
    (["--workers", "-1"], ["--workers"]),
    (["--profile", "nope"], ["profile", "nope"]),
], ids=["workers-negative", "profile-unknown"])
def test_study_bad_options(tmp_path, args, needles):
    p = tmp_path / "s.toml"
    p.write_text(BASE)
    rc, _, err = run_cli("study", p, "--out", tmp_path / "out", "--no-progress", *args)
    assert_bad_input(rc, err, *needles)
    assert not (tmp_path / "out" / "cases").exists()


PLANS = [
    ("grid-huge", ["--grid", "100000"], ["--grid", "100000"]),
    ("grid-one", ["--grid", "1"], ["--grid"]),
    ("size-huge", ["--size", "100000"], ["--size"]),
    ("size-tiny", ["--size", "4"], ["--size"]),
    ("fov-nan", ["--fov", "nan"], ["--fov", "finite"]),
    ("baseline-inf", ["--baseline", "inf"], ["--baseline", "finite"]),
    ("baseline-negative", ["--baseline", "-500"], ["baseline_m", "-500"]),
    ("projection-unknown", ["--projection", "fisheye9"], ["fisheye9"]),
    ("fov-500", ["--fov", "500"], ["500"]),
    ("base-order", ["--base-min", "3000", "--base-max", "500"], ["base_min_m"]),
    ("pixel-sigma-zero", ["--pixel-sigma", "0"], ["pixel_sigma_px"]),
    ("max-zenith-95", ["--max-zenith", "95"], ["max_zenith_deg"]),
]


@pytest.mark.parametrize("args, needles", [c[1:] for c in PLANS], ids=[c[0] for c in PLANS])
def test_plan_bad_options(tmp_path, args, needles):
    rc, _, err = run_cli("plan", "--size", 128, "--grid", 5, "--out", tmp_path / "p", *args)
    assert_bad_input(rc, err, *needles)
    assert tree(tmp_path) == []


def test_plan_refuses_a_users_folder(tmp_path):
    u = tmp_path / "u"
    u.mkdir()
    (u / "notes.txt").write_text("x")
    rc, _, err = run_cli("plan", "--size", 128, "--grid", 5, "--baseline", 700, "--out", u)
    assert_bad_input(rc, err, str(u), "--force")
    assert tree(tmp_path) == ["u", "u/notes.txt"]
    rc, _, err = run_cli("plan", "--size", 128, "--grid", 5, "--baseline", 700, "--out", u, "--force")
    assert rc == 0, err
    assert sorted(p.name for p in u.iterdir()) == [".allsky-output.json", "plan.json", "plan_baseline.png",
                                                    "plan_map.png"]


@pytest.mark.parametrize("exc, code, needles", [
    (MemoryError(), 2, ["out of memory"]),
    (OSError(28, "No space left on device", "/x/y"), 2, ["/x/y", "No space left", "disk is full"]),
    (PermissionError(13, "Permission denied", "/x/z"), 2, ["/x/z", "Permission denied"]),
    (UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"), 2, ["UTF-8"]),
    (KeyError("lens"), 1, ["internal error", "KeyError", "report"]),
    (ZeroDivisionError("division by zero"), 1, ["internal error", "--debug"]),
], ids=["memory", "disk-full", "permission", "unicode", "keyerror", "zerodivision"])
def test_cli_maps_every_exception(monkeypatch, exc, code, needles):
    import synth.commands.score as score

    def boom(args):
        raise exc

    monkeypatch.setattr(score, "run", boom)
    rc, _, err = run_cli("score", "somewhere")
    assert rc == code and "Traceback" not in err
    assert len([ln for ln in err.splitlines() if ln.strip()]) == 1
    for n in needles:
        assert n in err, err


def test_debug_keeps_the_traceback(monkeypatch):
    import synth.commands.score as score

    def boom(args):
        raise KeyError("lens")

    monkeypatch.setattr(score, "run", boom)
    rc, _, err = run_cli("score", "somewhere", "--debug")
    assert rc == 1 and "Traceback" in err and "KeyError" in err


def test_multi_line_messages_become_one_line(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('name = "x"\n[site]\nlatitude_deg = 100\n')
    rc, _, err = run_cli("render", p, "--out", tmp_path / "o")
    assert rc == 2
    assert len([ln for ln in err.splitlines() if ln.strip()]) == 1 and "site.latitude_deg" in err


@pytest.mark.parametrize("verb", ["estimate", "score", "calibrate"])
def test_missing_directory(tmp_path, verb):
    rc, _, err = run_cli(verb, tmp_path / "nowhere")
    assert_bad_input(rc, err, "nowhere")
    assert tree(tmp_path) == []


def test_concurrent_estimate_is_refused(pair):
    from allsky_core.io import output_lock

    with output_lock(pair / "estimates.json"):
        rc, _, err = run_cli("estimate", pair)
    assert_bad_input(rc, err, "estimates.json", "another allsky run")
