"""``allsky ingest CAMPAIGN.toml [--images ROOT] --out DIR``: a real campaign -> an observation directory.

Reads the campaign file (``docs/formats.md``, "Campaign file"), finds and times every
station's images, groups exposure brackets, pairs the stations by time, optionally fuses
each bracket, and writes ``DIR/<station>/observation.json`` for all stations or none
(:mod:`allsky_core.campaign.ingest`). Prints progress and a summary.
"""

from __future__ import annotations

from allsky_core.campaign.ingest import ingest_campaign


def run(args) -> int:
    doc = ingest_campaign(args.campaign, args.out, args.images, copy=args.copy, force=args.force,
                          progress=not args.no_progress,
                          fuse_resolution="full" if getattr(args, "full_fusion", False) else None)
    binned = {n: b for n, b in (doc.get("fuse_binned") or {}).items() if b > 1}
    fused_at = (f" ({doc['fuse_resolution']} resolution" + (", binned " + ", ".join(
        f"{n} x{b}" for n, b in binned.items()) if binned else "") + ")") if doc["fuse"] != "none" else ""
    print(f"campaign {doc['campaign']}: {len(doc['frames'])} matched frame(s), fuse = {doc['fuse']}{fused_at}, "
          f"images {'copied' if doc['copied'] else 'referenced'} from {doc['images_root']}")
    for name, st in doc["stations"].items():
        w, h = st["size"]
        line = f"  {name:<16} {st['frames']} frame(s), {w}x{h} px"
        if st["dropped"]:
            line += f", {len(st['dropped'])} without a partner dropped"
        print(line)
    if doc["frames"]:
        first = doc["frames"][0]
        print("  first frame: " + ", ".join(f"{n} {t}" for n, t in first.items()))
    print(f"{args.out}: written in {doc['elapsed_s']:.1f} s")
    return 0
