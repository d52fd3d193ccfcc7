"""``allsky estimate DIR``: run every estimator on a render directory; writes ``DIR/estimates.json``.

Exit status: 0 when every station has estimates and every failed estimator
failed the expected way (nothing to detect, too few points: the record says
why); 3 (partial success) when a station has no successful estimate at all or
an estimator broke with an unexpected error; 2 when no estimator succeeded
(``estimates.json`` is still written, with every reason) or the input is bad.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from allsky_core.errors import InputError
from allsky_core.pipeline import estimate_dir

#: Exit status of a partial success (synth.cli.EXIT_PARTIAL).
EXIT_PARTIAL = 3


def run(args) -> int:
    from allsky_core.io import clean_leftovers, output_lock, read_json  # noqa: PLC0415
    from allsky_core.pipeline.observation import station_dirs  # noqa: PLC0415

    root = Path(args.dir)
    station_dirs(root)  # a missing folder is named before anything is written
    target = root / "estimates.json"
    with output_lock(target):
        clean_leftovers(target)
        path = estimate_dir(root)
    doc = read_json(path)
    recs = doc["records"]
    status = Counter(r["status"] for r in recs)
    by_est = Counter((r["estimator"], r["method"], r["status"]) for r in recs)
    for (est, method, st), n in sorted(by_est.items()):
        print(f"  {est:<24} {method:<22} {st:<7} {n}")
    for r in recs:
        if r["status"] == "failed":
            print(f"  failed: {r['estimator']}/{r['method']} at {r['station']}: {r['reason']}")
    print(f"{path}: {status.get('ok', 0)} estimates, {status.get('failed', 0)} failed estimators")
    failed = [r for r in recs if r["status"] == "failed"]
    if not status.get("ok"):
        first = failed[0]["reason"] if failed else "no estimator produced a record"
        raise InputError(f"{root}: no estimator succeeded ({len(failed)} failed; first: {first}); "
                         f"the reasons are in {path}")
    stations = sorted({s for r in recs for s in str(r["station"]).split("+")})
    without = [s for s in stations if not any(r["status"] == "ok" and s in str(r["station"]).split("+")
                                              for r in recs)]
    crashed = [r for r in failed if not (r.get("diagnostics") or {}).get("expected", True)]
    if without or crashed:
        import sys  # noqa: PLC0415

        if without:
            print(f"allsky estimate: partial: no successful estimate for station(s) {', '.join(without)}",
                  file=sys.stderr)
        for r in crashed:
            print(f"allsky estimate: partial: {r['estimator']}/{r['method']} at {r['station']} broke: {r['reason']}",
                  file=sys.stderr)
        return EXIT_PARTIAL
    return 0
