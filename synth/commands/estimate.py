"""``allsky estimate DIR``: run every estimator on a render directory; writes ``DIR/estimates.json``."""

from __future__ import annotations

from collections import Counter

from allsky_core.pipeline import estimate_dir


def run(args) -> int:
    path = estimate_dir(args.dir)
    import json  # noqa: PLC0415

    doc = json.loads(path.read_text())
    recs = doc["records"]
    status = Counter(r["status"] for r in recs)
    by_est = Counter((r["estimator"], r["method"], r["status"]) for r in recs)
    for (est, method, st), n in sorted(by_est.items()):
        print(f"  {est:<24} {method:<22} {st:<7} {n}")
    for r in recs:
        if r["status"] == "failed":
            print(f"  failed: {r['estimator']}/{r['method']} at {r['station']}: {r['reason']}")
    print(f"{path}: {status.get('ok', 0)} estimates, {status.get('failed', 0)} failed estimators")
    return 0
