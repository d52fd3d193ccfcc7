"""Study files, case expansion, bad input and a tiny sweep run in-process."""

import json
import os

import pytest

from synth.cli import main
from synth.harness.factors import StudyError, apply_scene_factors
from synth.harness.study import expand_cases, load_study, run_study

TINY = """
name = "tiny"
scene = "test_pair"
[render]
size = 40
spp = 1
[factors]
projection = ["equidistant", "stereographic"]
cloud_base_m = [1000, 2000]
"""


def _study(tmp_path, text=TINY, name="tiny.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_builtin_studies_load_and_expand():
    sizes = {}
    for name in ("lens-comparison", "baseline", "mounting", "thesis-reproduction", "resolution", "base_shape"):
        for profile in (None, "small"):
            spec = load_study(name, profile=profile)
            cases = expand_cases(spec)
            assert len({c.case_id for c in cases}) == len(cases) == spec.n_cases
            sizes[(name, profile)] = len(cases)
    assert sizes[("lens-comparison", None)] == 4 * 6 * 3
    assert set(load_study("thesis-reproduction").factors["method"]) == {"thesis", "auto"}
    assert sizes[("resolution", None)] == 4 * 2 * 2 and sizes[("resolution", "small")] == 3 * 2
    assert sizes[("base_shape", None)] == 3 * 2 * 2 and sizes[("base_shape", "small")] == 3 * 2


def test_case_ids_are_stable_and_change_with_the_case(tmp_path):
    a = expand_cases(load_study(_study(tmp_path)))
    b = expand_cases(load_study(_study(tmp_path)))
    assert [c.case_id for c in a] == [c.case_id for c in b]
    c = expand_cases(load_study(_study(tmp_path, TINY.replace("spp = 1", "spp = 2"), "t2.toml")))
    assert not {x.case_id for x in a} & {x.case_id for x in c}


def test_factors_edit_the_scene():
    spec = load_study("baseline")
    scene = apply_scene_factors(spec.scene, {"baseline_m": 1000, "cloud_base_m": 2000, "tilt_deg": 2.0,
                                             "projection": "equisolid", "seed": 7, "cloud_texture": 0.3,
                                             "base_rounding": 0.5})
    a, b = scene["stations"][0]["enu_m"], scene["stations"][1]["enu_m"]
    assert ((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2) ** 0.5 == pytest.approx(1000.0)
    assert all(c["base_altitude_m"] == 2020.0 and c["top_altitude_m"] > 2020.0 for c in scene["clouds"])
    assert all(s["camera"]["tilt_deg"] == 2.0 and s["camera"]["projection"] == "equisolid" for s in scene["stations"])
    assert scene["render"]["seed"] == 7 and scene["render"]["cloud_texture"] == 0.3
    assert all(c["base_rounding"] == 0.5 for c in scene["clouds"])
    from synth.scene import load_scene

    load_scene(scene)  # still a valid scene


def test_tilt_stations_levels_the_other_stations():
    spec = load_study("mounting", profile="small")
    assert spec.factors["method"] == ["auto", "level"] and spec.factors["tilt_stations"] == ["B"]
    tilt = {k: [s["camera"]["tilt_deg"] for s in apply_scene_factors(spec.scene, {"tilt_deg": 2.0, "tilt_stations": k})
                ["stations"]] for k in ("all", "B", "A+B")}
    assert tilt == {"all": [2.0, 2.0], "B": [0.0, 2.0], "A+B": [2.0, 2.0]}
    with pytest.raises(StudyError, match="tilt_stations: unknown station.*'C'"):
        apply_scene_factors(spec.scene, {"tilt_deg": 2.0, "tilt_stations": "C"})


@pytest.mark.parametrize("text, match", [
    (TINY.replace("cloud_base_m =", "cloud_bse_m ="), "unknown factor 'cloud_bse_m'"),
    (TINY.replace("[1000, 2000]", "[]"), "cloud_base_m: empty range"),
    (TINY.replace("[1000, 2000]", "1000"), "expected a list"),
    (TINY + "\n[nonsense]\nx = 1\n", "unknown key"),
    (TINY.replace('scene = "test_pair"', 'scene = "no_such_scene"'), "scene"),
])
def test_bad_study_files(tmp_path, text, match, capsys):
    p = _study(tmp_path, text, "bad.toml")
    with pytest.raises(StudyError, match=match):
        load_study(p)
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.csv").write_text("previous results\n")
    assert main(["study", str(p), "--out", str(out), "--workers", "0"]) == 2
    assert match.split("'")[0].split(":")[0] in capsys.readouterr().err
    assert (out / "results.csv").read_text() == "previous results\n"
    assert sorted(os.listdir(out)) == ["results.csv"]


def test_unknown_profile(tmp_path):
    with pytest.raises(StudyError, match="unknown profile 'big'"):
        load_study(_study(tmp_path), profile="big")


def test_dead_scheduler_is_a_clear_error(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.csv").write_text("previous results\n")
    import time

    t0 = time.monotonic()
    assert main(["study", str(_study(tmp_path)), "--out", str(out), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert time.monotonic() - t0 < 30
    assert "no Dask scheduler answered" in capsys.readouterr().err
    assert sorted(os.listdir(out)) == ["results.csv"]
    assert (out / "results.csv").read_text() == "previous results\n"


def test_tiny_study_in_process_and_resume(tmp_path):
    spec = load_study(_study(tmp_path, TINY.replace('["equidistant", "stereographic"]', '["stereographic"]')))
    out = tmp_path / "out"
    res = run_study(spec, out, workers=0, progress=False, fingerprint="tiny-code")
    assert res.n_cases == 2 and res.n_run == 2 and res.n_errors == 0
    import pandas as pd

    df = pd.read_csv(res.results_csv)
    assert set(df["case_id"]) == {c.case_id for c in expand_cases(spec)}
    assert {"projection", "cloud_base_m", "estimator", "quantity", "error"} <= set(df.columns)
    assert (out / "results.parquet").exists() and (out / "report.md").exists()
    report = (out / "report.md").read_text()
    assert "median" in report.lower() and "P95" in report
    marks = {p.parent.name: json.loads(p.read_text())["run"] for p in out.glob("cases/*/done.json")}
    again = run_study(spec, out, workers=0, progress=False, fingerprint="tiny-code")
    assert again.n_skipped == 2 and again.n_run == 0
    assert marks == {p.parent.name: json.loads(p.read_text())["run"] for p in out.glob("cases/*/done.json")}


@pytest.mark.slow
def test_study_on_an_existing_scheduler(tmp_path):
    """`--scheduler ADDRESS` runs the same study unchanged on a cluster that is already up."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        out = tmp_path / "out"
        text = TINY.replace('["equidistant", "stereographic"]', '["equisolid"]').replace("[1000, 2000]", "[1500]")
        assert main(["study", str(_study(tmp_path, text)), "--out", str(out), "--scheduler",
                     cluster.scheduler_address, "--no-progress"]) == 0
    import pandas as pd

    cases = pd.read_csv(out / "cases.csv")
    assert len(cases) == 1 and (cases["status"] == "ok").all()
    assert (cases["drjit_threads"] >= 1).all()


def test_a_case_whose_scene_fails_is_recorded_as_failed(tmp_path):
    import dataclasses

    text = TINY.replace('projection = ["equidistant", "stereographic"]', 'fov_deg = [250.0]').replace(
        "[1000, 2000]", "[1000]")
    # load_study refuses such a study before anything runs; a case that fails all the same (a scene
    # that passes the study's checks but not the renderer) is still recorded as failed
    with pytest.raises(StudyError, match="fov_deg"):
        load_study(_study(tmp_path, text))
    valid = load_study(_study(tmp_path, text.replace("fov_deg = [250.0]", "fov_deg = [180.0]")))
    spec = dataclasses.replace(valid, factors={**valid.factors, "fov_deg": [250.0]})
    res = run_study(spec, tmp_path / "out", workers=0, progress=False)
    assert res.n_cases == 1 and res.n_failed == 1 and res.n_errors == 0
    (case,) = list((tmp_path / "out" / "cases").glob("*/case.json"))
    rec = json.loads(case.read_text())
    assert rec["status"] == "failed" and "fov_deg" in rec["reason"]


@pytest.mark.slow
def test_local_workers_get_as_many_blas_threads_as_dr_jit_threads(monkeypatch):
    """Each LocalCluster worker's BLAS pools are sized like its Dr.Jit pool (no oversubscription)."""
    from synth.harness.study import BLAS_THREAD_VARIABLES, _Runner

    for k in BLAS_THREAD_VARIABLES:
        monkeypatch.delenv(k, raising=False)
    runner = _Runner(workers=1, scheduler=None)
    try:
        env = runner.client.run(lambda: {k: __import__("os").environ.get(k) for k in BLAS_THREAD_VARIABLES})
    finally:
        runner.client.close()
        runner.cluster.close()
    (got,) = env.values()
    assert got == {k: str(runner.threads) for k in BLAS_THREAD_VARIABLES}


def test_integrity_study_renders_microphysical_clouds_and_its_old_runs_stay_bulk():
    from synth.scene import Scene

    new = load_study("integrity")
    assert new.render["cloud_optics"] == "microphysical" and new.render["denoise"] is True
    assert new.render["max_depth"] >= 64
    old = load_study("integrity", profile="reporting9")
    assert old.render["cloud_optics"] == "bulk" and old.render["max_depth"] == 16 and old.render["denoise"] is False
    for spec in (new, old):
        case = expand_cases(spec)[0]
        r = Scene.model_validate(case.scene).render
        assert r.cloud_optics == spec.render["cloud_optics"] and r.denoise == spec.render["denoise"]
