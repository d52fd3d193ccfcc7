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
        "allsky_core.cloudiness, allsky_core.uncertainty, allsky_core.pipeline, allsky_core.io; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in %r))" % (FORBIDDEN,)
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def _project_imports():
    """module -> set of project modules it imports (at module level or inside functions)."""
    root = CORE.parent
    modules = {}
    for pkg in ("allsky_core", "synth"):
        for path in (root / pkg).rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            modules[name] = path
    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            deps |= {t for t in targets if t in modules and t != name and not name.startswith(t + ".")}
        graph[name] = deps
    return graph


def test_no_import_cycles_between_project_modules():
    """No module imports another that imports it back, lazily or not (the three former
    two-file circles: uncertainty intervals/propagation, synth backend/sensor, harness report/study)."""
    graph = _project_imports()
    cycles = sorted({tuple(sorted((a, b))) for a, deps in graph.items() for b in deps if a in graph.get(b, ())})
    assert cycles == []
