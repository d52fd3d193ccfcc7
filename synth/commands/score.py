"""``allsky score DIR``: compare ``DIR/estimates.json`` with the truth; writes ``DIR/score.json``."""

from __future__ import annotations

from pathlib import Path

from synth.harness.score import format_table, score_dir


def run(args) -> int:
    scores = score_dir(args.dir)
    print(format_table(scores))
    print(f"{Path(args.dir) / 'score.json'}")
    return 0
