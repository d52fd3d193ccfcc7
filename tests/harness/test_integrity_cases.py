"""The issue's three integrity cases, replayed from committed pipeline products (no render).

``tests/data/integrity/<case>/`` holds what the field pipeline had before its integrity stage on a
render of the case: every calibration, cloud-base, location, width and top record, each station's
calibration and first-frame cloud mask, and the truth of each scored record (from ``allsky score``):

* ``demo128``: the demo scene (``scenes/default.toml``) at 128 px, 16 spp: a 12.7 km top over a 1.9 km
  cloud, a ~480 m top below every true base, no sun heading at either station;
* ``diag256``: ``scenes/integrity_diagonal.toml`` at 256 px, 32 spp (the issue's case at 512 px);
* ``turned256``: ``scenes/integrity_diagonal_turned.toml`` at 256 px, 32 spp (mounts 40 and 200 deg,
  the sun not detected, headings from the field team's +-3 deg readings).

Each record must either hold the truth in its 95 % interval or be flagged (``degraded`` or
``unavailable``) with its reason; none flagged ``ok`` may miss.
"""

import gzip
import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from allsky_core.calibration import Calibration
from allsky_core.pipeline.integrity import run_integrity

DATA = Path(__file__).resolve().parents[1] / "data" / "integrity"


def _key(r):
    return "|".join(str(r.get(k)) for k in ("estimator", "method", "quantity", "station", "cloud"))


def replay(case: str):
    """The case's records after the integrity stage, and the truth per record key."""
    doc = json.loads(gzip.decompress((DATA / case / "case.json.gz").read_bytes()))
    npz = np.load(DATA / case / "masks.npz")
    shape = tuple(int(x) for x in npz["shape"])
    masks = {(st, 0): np.unpackbits(npz[st])[: shape[0] * shape[1]].reshape(shape).astype(bool)
             for st in doc["stations"]}
    stations = [SimpleNamespace(name=n, altitude_m=s["altitude_m"]) for n, s in doc["stations"].items()]
    ctx = SimpleNamespace(
        obs=SimpleNamespace(stations=stations, reference=SimpleNamespace(altitude_m=doc["reference_altitude_m"])),
        options=SimpleNamespace(location_split=doc["location_split"]), records=doc["records"], cloud_masks=masks,
        calibrations={n: Calibration.from_dict(c) for n, c in doc["calibrations"].items()},
        positions_enu_m={n: np.asarray(s["enu_m"], float) for n, s in doc["stations"].items()})
    run_integrity(ctx)
    return ctx.records, doc["truth"]


def _held(r, t) -> bool:
    lo, hi = r["ci95"]
    if r["quantity"] == "heading_deg":
        return abs((r["estimate"] - t + 180.0) % 360.0 - 180.0) <= (hi - lo) / 2
    return lo <= t <= hi


def check(case: str) -> dict:
    recs, truth = replay(case)
    out = {"held": 0, "flagged": 0, "n": 0, "bad": []}
    for r in recs:
        t = truth.get(_key(r))
        if t is None or r.get("status") != "ok":
            continue
        out["n"] += 1
        held = r.get("ci95") is not None and r["ci95"][0] is not None and _held(r, t["truth"])
        flagged = r.get("integrity") in ("degraded", "unavailable") and bool(r.get("integrity_reasons"))
        out["held"] += held
        out["flagged"] += (not held) and flagged
        if not held and not flagged:
            out["bad"].append((_key(r), r["estimate"], r.get("ci95"), t["truth"], r.get("integrity")))
    return out


@pytest.mark.parametrize("case", ["demo128", "diag256", "turned256"])
def test_every_record_holds_its_truth_or_is_flagged_with_its_reason(case):
    res = check(case)
    assert res["n"] > 40
    assert not res["bad"], res["bad"]


def test_demo_scene_tops_are_flagged_with_their_reasons():
    recs, truth = replay("demo128")
    tops = [r for r in recs if r["quantity"] == "cloud_top_altitude_m" and r["status"] == "ok"]
    high = [r for r in tops if r["estimate"] > 8000.0]  # the 1.9 km cloud read as a 8.7-12.7 km top
    assert high and all(r["integrity"] == "unavailable" and not r["interval_claimed"] for r in high)
    assert all(any("no information" in x for x in r["integrity_reasons"]) for r in high)
    low = [r for r in tops if r["estimate"] < 1000.0]  # below the lowest true base (1000 m)
    assert low and all(r["integrity"] == "unavailable" for r in low)
    assert all(any("silhouettes of its region agree" in x for x in r["integrity_reasons"]) for r in low)
    # no heading record is left without a sigma or a reason
    for r in recs:
        if r["quantity"] == "heading_deg":
            assert r.get("sigma") is not None or r.get("sigma_missing_reason"), r


def test_turned_mounts_keep_the_field_teams_headings_and_say_so():
    recs, truth = replay("turned256")
    heads = {r["station"]: r for r in recs if r["quantity"] == "heading_deg" and r["status"] == "ok"}
    for st, true_heading in (("A", 40.0), ("B", 200.0)):
        r = heads[st]
        assert r["method"] == "auto+compass" and r["integrity"] == "degraded"
        assert any("nominal mount" in x for x in r["integrity_reasons"])
        assert r["ci95"][0] <= true_heading <= r["ci95"][1]
