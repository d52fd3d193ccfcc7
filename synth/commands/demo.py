"""``allsky demo``: render the built-in default scene, estimate, score, print the scorecard and the report path."""

from __future__ import annotations

import time
from pathlib import Path

from allsky_core.pipeline import estimate_dir
from synth.harness.scene_report import write_scene_report
from synth.harness.score import format_table, score_dir, scorecard


def run(args) -> int:
    from synth.render import render_scene  # noqa: PLC0415
    from synth.scene import load_scene  # noqa: PLC0415

    from allsky_core.io import normalize_output_path  # noqa: PLC0415

    out = normalize_output_path(Path(args.out) if args.out else Path("renders") / "default")
    t0 = time.perf_counter()
    scene = load_scene("default")
    render_dir = Path(render_scene(scene, out, size=args.size, spp=args.spp, progress=True,
                                   force=bool(getattr(args, "force", False))))
    t1 = time.perf_counter()
    artifacts: dict = {}
    est_path = estimate_dir(render_dir, artifacts=artifacts)
    t2 = time.perf_counter()
    scores = score_dir(render_dir)
    import json  # noqa: PLC0415

    report = write_scene_report(render_dir, scores, json.loads(est_path.read_text()), artifacts)
    print(format_table(scores))
    print(f"render {t1 - t0:.1f} s, estimate {t2 - t1:.1f} s, score and report {time.perf_counter() - t2:.1f} s")
    print(f"estimates: {est_path}")
    print(f"scores: {render_dir / 'score.json'}")
    print()
    print(f"Scorecard of the default scene ({render_dir}):")
    print(scorecard(scores))
    print(f"report: {report}")
    return 0
