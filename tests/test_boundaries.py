"""Package boundaries: allsky_core never imports synth or Mitsuba."""

import ast
import pathlib
import subprocess
import sys

CORE = pathlib.Path(__file__).resolve().parents[1] / "allsky_core"
FORBIDDEN = ("synth", "mitsuba", "drjit")


def test_allsky_core_sources_import_no_renderer():
    offenders = []
    for path in CORE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            offenders += [f"{path.relative_to(CORE)}: {n}" for n in names if n.split(".")[0] in FORBIDDEN]
    assert offenders == []


def test_importing_allsky_core_loads_no_renderer():
    code = (
        "import sys, allsky_core, allsky_core.calibration, allsky_core.geometry, "
        "allsky_core.cloudiness, allsky_core.uncertainty; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in %r))" % (FORBIDDEN,)
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
