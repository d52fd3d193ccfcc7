"""`allsky demo` at a tiny size: scorecard and report."""

import pytest

from synth.cli import main


@pytest.mark.slow
def test_demo_tiny(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--size", "48", "--spp", "1"]) == 0
    text = capsys.readouterr().out
    assert "records scored" in text
    report = out / "report.md"
    assert f"report: {report}" in text and report.is_file()
    # it ends with the scorecard and then the report path
    lines = text.rstrip().splitlines()
    assert lines[-1] == f"report: {report}"
    card = text[text.index("Scorecard of the default scene"):]
    assert "median_abs_error" in card and "ci95_cover_%" in card and "cloud_base_altitude_m" in card
    md = report.read_text()
    assert "## Scores" in md and "## Geo-referenced map" in md and "![A](A/frame_000.png)" in md
    assert (out / "score.json").is_file() and (out / "estimates.json").is_file()
