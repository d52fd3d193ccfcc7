"""Ingest a real campaign: its images and metadata -> an observation directory, all or none.

:func:`plan_ingest` finds, times, groups and pairs every file and checks everything it can
without writing (a bad campaign fails here, with nothing written); :func:`write_ingest`
writes ``DIR/<station>/observation.json`` for every station (``allsky-observation/1``, see
``docs/formats.md``) and the marker ``DIR/ingest.json``, into a temporary sibling of ``DIR``
that is renamed into place at the end (:func:`allsky_core.io.atomic_directory`).

``DIR`` may be missing or empty; a non-empty ``DIR`` is replaced only when it holds the
marker of a previous ingest and ``force`` is set. Source images are referenced where they
lie (absolute paths) or, with ``copy``, copied into ``<station>/images/`` and referenced
relative to the station folder. A fused bracket is written once into the station folder.

Fusion resolution (campaign key ``fuse_resolution``): the estimate bins a full-size sensor's
frames to its working resolution (:mod:`allsky_core.pipeline.working`), so by default
(``"working"``) each member is binned to that size first (:func:`~allsky_core.pipeline.working.read_binned`)
and the binned members are fused: the fused frame is written binned, with ``frames[].binned``
in ``observation.json``, and the full-size members stay referenced in ``brackets`` for
``allsky calibrate``, which fuses them at full size. ``"full"`` (``allsky ingest --full-fusion``)
fuses every pixel as before. Frames the working rule leaves at full size (``s = 1``: every
render the harness makes) are fused at full size either way, bit for bit as before.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import pathlib
import shutil
import sys
import time

from pydantic import ValidationError

from allsky_core.campaign.brackets import fuse_bracket
from allsky_core.campaign.frames import Frame, default_member, group_brackets, pair_frames, scan_station
from allsky_core.campaign.schema import Campaign, CampaignError, EstimateSpec, load_campaign
from allsky_core.errors import InputError
from allsky_core.formats import OBSERVATION_FORMAT
from allsky_core.io import atomic_directory, atomic_write_image, atomic_write_json, read_json

__all__ = ["INGEST_FORMAT", "MARKER", "ingest_estimate_defaults", "IngestPlan", "plan_ingest", "write_ingest", "ingest_campaign",
           "check_output_dir"]

#: Format tag of the marker file that identifies an ingest output.
INGEST_FORMAT = "allsky-ingest/1"
#: Name of that marker file, at the top of the output directory.
MARKER = "ingest.json"


def ingest_estimate_defaults(directory) -> dict:
    """The campaign's ``[estimate]`` defaults recorded in an ingest's :data:`MARKER` ({} for any other
    observation directory), as :class:`~allsky_core.pipeline.context.EstimateOptions` arguments."""
    import json  # noqa: PLC0415

    path = pathlib.Path(directory) / MARKER
    if not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable ingest record ({exc})") from exc
    est = doc.get("estimate", {}) if isinstance(doc, dict) else None
    try:
        return EstimateSpec.model_validate(est).defaults()
    except ValidationError as exc:
        raise InputError(f"{path}: field 'estimate': expected the campaign's [estimate] table "
                         f"({{'pair_heading': true|false}}), got {est!r}") from exc


def _utc(t: _dt.datetime) -> str:
    t = t.astimezone(_dt.timezone.utc)
    s = t.strftime("%Y-%m-%dT%H:%M:%S")
    if t.microsecond:
        s += f".{t.microsecond:06d}".rstrip("0")
    return s + "Z"


@dataclasses.dataclass
class IngestPlan:
    """Everything to write, checked, before anything is written.

    Parameters
    ----------
    campaign : Campaign
    source : pathlib.Path or None
        The campaign file.
    images_root : pathlib.Path
        Folder the stations' ``folder`` entries are relative to.
    sets : list of dict
        Matched frames: station -> :class:`~allsky_core.campaign.frames.Frame`, in time order.
    dropped : dict
        station -> frames without partners at every station.
    defaults : list of dict
        Per set, station -> index of the default member (when not fused).
    positions : dict
        station -> (latitude_deg, longitude_deg, altitude_m) [deg, deg, m].
    """

    campaign: Campaign
    source: pathlib.Path | None
    images_root: pathlib.Path
    sets: list
    dropped: dict
    defaults: list
    positions: dict

    @property
    def station_names(self) -> list:
        return [s.name for s in self.campaign.stations]

    def source_files(self) -> list:
        """Every source file of the matched frames [-]."""
        return [m.path for st in self.sets for fr in st.values() for m in fr.members]


def plan_ingest(campaign, images_root=None) -> IngestPlan:
    """Find, time, group and pair a campaign's images; write nothing.

    Parameters
    ----------
    campaign : str, pathlib.Path, dict or Campaign
        The campaign file (or a built-in campaign's name, or a dict of its structure).
    images_root : path, optional
        Folder that station folders are relative to (``--images``); default the campaign
        file's folder.

    Returns
    -------
    IngestPlan

    Raises
    ------
    CampaignError
        A bad campaign file, missing folder, no files matched, a file without a time,
        bracket members of different sizes, frames of one station of different sizes,
        or stations with no common time.
    """
    if isinstance(campaign, Campaign):
        camp, source = campaign, None
    else:
        camp, source = load_campaign(campaign)
    if images_root is None:
        images_root = source.parent if source is not None else pathlib.Path.cwd()
    root = pathlib.Path(images_root)
    if not root.is_dir():
        raise CampaignError(f"{root}: images folder (--images) not found")
    tol = camp.frames
    frames = {}
    for st in camp.stations:
        frames[st.name] = group_brackets(scan_station(camp, st, root), tol.bracket_tolerance_s)
    order = [s.name for s in camp.stations]
    if len(order) > 1:
        sets, dropped = pair_frames(frames, order, tol.pair_tolerance_s)
    else:
        sets, dropped = [{order[0]: f} for f in frames[order[0]]], {order[0]: []}
    for name in order:
        sizes = {}
        for st in sets:
            sizes.setdefault(st[name].size, st[name].members[0].path)
        if len(sizes) > 1:
            desc = ", ".join(f"{p.name} {w}x{h}" for (w, h), p in sizes.items())
            raise CampaignError(f"station {name!r}: frames of different image sizes ({desc}); "
                                "the frames of one station must have one size")
    defaults = []
    origin = f"{source or 'campaign'}: default_exposure"
    for st in sets:
        defaults.append({n: default_member(fr, camp.default_exposure, origin) for n, fr in st.items()})
    return IngestPlan(camp, source, root.resolve(), sets, dropped, defaults, camp.positions())


def check_output_dir(out, force: bool = False) -> str:
    """Whether ``out`` may be written: ``"new"``, ``"empty"`` or ``"replace"`` (a previous ingest).

    Raises
    ------
    CampaignError
        When ``out`` is a file, a non-empty folder without the ingest marker, or a previous
        ingest and ``force`` is not set.
    """
    out = pathlib.Path(out)
    if not out.exists():
        return "new"
    if not out.is_dir():
        raise CampaignError(f"{out}: --out exists and is not a directory")
    if not any(out.iterdir()):
        return "empty"
    marker = out / MARKER
    is_ingest = False
    if marker.is_file():
        try:
            doc = read_json(marker)
            is_ingest = isinstance(doc, dict) and doc.get("format") == INGEST_FORMAT
        except Exception:  # noqa: BLE001  (an unreadable marker is no marker)
            is_ingest = False
    if not is_ingest:
        raise CampaignError(f"{out}: --out is not empty and is not the output of a previous ingest "
                            f"(no {MARKER} with format {INGEST_FORMAT!r}); refusing to replace it")
    if not force:
        raise CampaignError(f"{out}: --out holds a previous ingest; pass --force to replace it")
    return "replace"


def _within(path: pathlib.Path, folder: pathlib.Path) -> bool:
    try:
        path.resolve().relative_to(folder.resolve())
        return True
    except ValueError:
        return False


def _station_doc(plan: IngestPlan, name: str) -> dict:
    camp = plan.campaign
    st = camp.station(name)
    lat, lon, alt = plan.positions[name]
    w, h = plan.sets[0][name].size
    first = plan.sets[0][name].members[0]
    camera = {"make": (st.camera.make if st.camera and st.camera.make else first.make),
              "model": (st.camera.model if st.camera and st.camera.model else first.model)}
    position = {"latitude_deg": lat, "longitude_deg": lon, "altitude_m": alt}
    if st.offset is not None:
        position["offset_from"] = {"station": st.offset.from_, "east_m": st.offset.east_m,
                                   "north_m": st.offset.north_m, "up_m": st.offset.up_m}
    return {
        "format": OBSERVATION_FORMAT,
        "scene": camp.name,
        "campaign": camp.name,
        "station": name,
        "position": position,
        "lens": {"projection": st.lens.projection, "fov_deg": st.lens.fov_deg, "width": w, "height": h},
        "camera": camera if any(camera.values()) else None,
        "mount": None if st.mount is None else st.mount.model_dump(),
        "wind": None if camp.wind is None else camp.wind.model_dump(),
        "time_zone": camp.time_zone,
        "frames": [],
    }


def write_ingest(plan: IngestPlan, out, *, copy: bool = False, force: bool = False, progress: bool = True) -> dict:
    """Write the observation directory of a plan, all stations or none.

    Parameters
    ----------
    plan : IngestPlan
    out : path
        Output directory (missing, empty, or a previous ingest with ``force``).
    copy : bool
        Copy the source images into ``<station>/images/`` instead of referencing them.
    force : bool
        Replace a previous ingest output.
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    dict
        The marker document written to ``DIR/ingest.json`` (stations, frames, dropped frames,
        fusion, timing).
    """
    from tqdm import tqdm  # noqa: PLC0415

    out = pathlib.Path(out)
    check_output_dir(out, force)
    for p in plan.source_files():
        if _within(p, out):
            raise CampaignError(f"{p}: a source image lies inside --out {out}; choose another --out")
    camp = plan.campaign
    t0 = time.perf_counter()
    fuse = camp.fuse
    ext = "jpg" if camp.fused_format == "jpeg" else "png"
    docs = {n: _station_doc(plan, n) for n in plan.station_names}
    scales = fusion_scales(plan) if fuse != "none" else {n: 1 for n in plan.station_names}
    n_fused = 0
    with atomic_directory(out) as tmp:
        for n in plan.station_names:
            (tmp / n).mkdir()
        bar = tqdm(total=len(plan.sets) * len(plan.station_names), desc=f"ingest {camp.name}", unit="frame",
                   file=sys.stderr, disable=not progress, leave=False)
        try:
            for i, st in enumerate(plan.sets):
                for n in plan.station_names:
                    fr: Frame = st[n]
                    sdir = tmp / n
                    refs = []
                    for m in fr.members:
                        if copy:
                            dest = sdir / "images" / m.relative
                            dest.parent.mkdir(parents=True, exist_ok=True)
                            shutil.copy2(m.path, dest)
                            refs.append(pathlib.PurePosixPath("images", m.relative).as_posix())
                        else:
                            refs.append(str(m.path))
                    entry = {"utc": _utc(fr.utc), "local_time": fr.local_time.isoformat()}
                    if len(fr.members) > 1:
                        entry["brackets"] = [
                            {"image": r, "exposure_s": m.exposure_s, "label": lab, "utc": _utc(m.utc)}
                            for r, m, lab in zip(refs, fr.members, fr.labels)
                        ]
                    if len(fr.members) > 1 and fuse != "none":
                        b = scales[n]
                        name = f"frame_{i:03d}_{fuse}.{ext}" if b == 1 else f"frame_{i:03d}_{fuse}_bin{b}.{ext}"
                        entry["image"] = _fuse_frame(fr, fuse, sdir / name, camp, b)
                        entry["fusion"] = {"method": fuse, "format": camp.fused_format,
                                           **({"jpeg_quality": camp.jpeg_quality}
                                              if camp.fused_format == "jpeg" else {}),
                                           "resolution": "working" if b > 1 else "full",
                                           **({"strip_rows": camp.fuse_strip_rows} if fuse == "mertens" else {})}
                        if b > 1:
                            entry["binned"] = b
                        n_fused += 1
                    else:
                        k = plan.defaults[i][n]
                        entry["image"] = refs[k]
                        if fr.members[k].exposure_s is not None:
                            entry["exposure_s"] = fr.members[k].exposure_s
                        if len(fr.members) > 1:
                            entry["default_exposure"] = fr.labels[k] if fr.labels[k] else k
                    docs[n]["frames"].append(entry)
                    bar.update(1)
        finally:
            bar.close()
        for n, doc in docs.items():
            atomic_write_json(tmp / n / "observation.json", doc)
        summary = {
            "format": INGEST_FORMAT,
            "campaign": camp.name,
            "campaign_file": None if plan.source is None else str(pathlib.Path(plan.source).resolve()),
            "images_root": str(plan.images_root),
            "copied": bool(copy),
            "fuse": fuse,
            **({"fuse_strip_rows": camp.fuse_strip_rows} if fuse == "mertens" else {}),
            **({"fuse_resolution": camp.fuse_resolution, "fuse_binned": scales} if fuse != "none" else {}),
            "stations": {n: {"frames": len(docs[n]["frames"]), "size": list(plan.sets[0][n].size),
                             "dropped": [_utc(f.utc) for f in plan.dropped.get(n, [])]}
                         for n in plan.station_names},
            "frames": [{n: _utc(st[n].utc) for n in plan.station_names} for st in plan.sets],
            "fused_images": n_fused,
            "estimate": camp.estimate.defaults(),
            "elapsed_s": round(time.perf_counter() - t0, 3),
        }
        atomic_write_json(tmp / MARKER, summary)
    return summary


def fusion_scales(plan: IngestPlan) -> dict:
    """Station -> binning factor of its fused frames: the estimate's working scale
    (:func:`allsky_core.pipeline.working.working_scale`, from the nominal lens, the full size and
    the shortest baseline) with ``fuse_resolution = "working"``, else 1."""
    from allsky_core.pipeline import working  # noqa: PLC0415

    names = plan.station_names
    if plan.campaign.fuse_resolution == "full" or not plan.sets:
        return {n: 1 for n in names}
    import numpy as np  # noqa: PLC0415
    import pymap3d  # noqa: PLC0415

    lat0, lon0, alt0 = plan.positions[names[0]]
    enu = {n: np.array(pymap3d.geodetic2enu(*plan.positions[n], lat0, lon0, alt0), float) for n in names}
    base = working.shortest_baselines(enu)
    out = {}
    for n in names:
        lens = plan.campaign.station(n).lens
        w, h = plan.sets[0][n].size
        out[n] = working.working_scale({"projection": lens.projection, "fov_deg": lens.fov_deg}, w, h, base[n])
    return out


def _fuse_frame(fr: Frame, method: str, dest: pathlib.Path, camp: Campaign, binned: int = 1) -> str:
    """Fuse one bracket to ``dest``: at full size, or (``binned > 1``) each member binned first
    (:func:`allsky_core.pipeline.working.read_binned`) and the binned members fused in one pass."""
    from allsky_core.pipeline.observation import read_image_uint8  # noqa: PLC0415
    from allsky_core.pipeline.working import read_binned  # noqa: PLC0415

    if binned > 1:
        w, h = fr.size
        images = [read_binned(m.path, binned, (h, w)) for m in fr.members]
    else:
        images = [read_image_uint8(m.path) for m in fr.members]
    fused = fuse_bracket(method, images, [m.exposure_s for m in fr.members], strip_rows=camp.fuse_strip_rows)
    del images
    atomic_write_image(dest, fused, format=camp.fused_format, jpeg_quality=camp.jpeg_quality)
    return dest.name


def ingest_campaign(campaign, out, images_root=None, *, copy: bool = False, force: bool = False,
                    progress: bool = True, fuse_resolution: str | None = None) -> dict:
    """Plan and write an ingest (see the module docstring); the marker document is returned.

    Parameters
    ----------
    campaign : str, pathlib.Path, dict or Campaign
        Campaign file, built-in name or dict.
    out : path
        Output directory.
    images_root : path, optional
        ``--images``: folder that station folders are relative to.
    copy, force, progress : bool
        See :func:`write_ingest`.
    fuse_resolution : {"working", "full"}, optional
        Overrides the campaign's ``fuse_resolution`` (``allsky ingest --full-fusion``: ``"full"``).

    Raises
    ------
    CampaignError
        On any bad input; nothing is written then.
    """
    check_output_dir(out, force)  # refuse early, before reading any image
    plan = plan_ingest(campaign, images_root)
    if fuse_resolution is not None:
        if fuse_resolution not in ("working", "full"):
            raise CampaignError(f"fuse_resolution: expected 'working' or 'full', got {fuse_resolution!r}")
        plan.campaign = plan.campaign.model_copy(update={"fuse_resolution": fuse_resolution})
    return write_ingest(plan, out, copy=copy, force=force, progress=progress)
