"""Finding a station's image files, timing them, grouping brackets and pairing stations.

Times: a file's clock reading (EXIF ``DateTimeOriginal`` with ``SubSecTimeOriginal``, or a
strptime pattern found in the file name) is local time in the campaign's ``time_zone``;
it is converted to UTC once, here. Exposure times come from EXIF ``ExposureTime`` [s].

Brackets: the files of one station whose times lie within ``bracket_tolerance_s`` of the
first file of a group form one frame; members are sorted by exposure time (shortest
first) and labelled ``low``/``high`` (two) or ``low``/``med``/``high`` (three).
Pairing: each frame of the first station takes, at every other station, the unused frame
nearest in time within ``pair_tolerance_s``; frames left without a partner are dropped.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import glob
import pathlib

from allsky_core.campaign.schema import Campaign, CampaignError, StationSpec

__all__ = [
    "SourceFile",
    "Frame",
    "find_files",
    "read_exif",
    "filename_time",
    "scan_station",
    "group_brackets",
    "bracket_labels",
    "pair_frames",
    "default_member",
]

#: EXIF tags (Exif sub-IFD unless noted).
_TAG_MAKE, _TAG_MODEL, _TAG_DATETIME = 0x010F, 0x0110, 0x0132
_TAG_EXPOSURE, _TAG_ORIGINAL, _TAG_SUBSEC = 0x829A, 0x9003, 0x9291
_EXIF_IFD = 0x8769


@dataclasses.dataclass(frozen=True)
class SourceFile:
    """One image file of a station, timed.

    Parameters
    ----------
    path : pathlib.Path
        Absolute path of the file [-].
    relative : str
        Path relative to the station's folder (POSIX separators) [-].
    station : str
        Station name [-].
    local_time : datetime.datetime
        Clock reading, aware, in the campaign's time zone [local time].
    utc : datetime.datetime
        The same instant in UTC [UTC].
    exposure_s : float or None
        EXIF ``ExposureTime`` [s]; None when absent.
    width, height : int
        Image size [px].
    make, model : str or None
        EXIF ``Make`` and ``Model``.
    """

    path: pathlib.Path
    relative: str
    station: str
    local_time: _dt.datetime
    utc: _dt.datetime
    exposure_s: float | None
    width: int
    height: int
    make: str | None = None
    model: str | None = None


@dataclasses.dataclass(frozen=True)
class Frame:
    """One moment of one station: a single file or an exposure bracket.

    Parameters
    ----------
    station : str
        Station name [-].
    members : tuple of SourceFile
        Sorted by exposure time, shortest first (time order when a single file).
    labels : tuple of (str or None)
        ``low``/``med``/``high`` per member (None where the bracket has more than three).
    """

    station: str
    members: tuple
    labels: tuple

    @property
    def utc(self) -> _dt.datetime:
        """Time of the frame: its earliest member [UTC]."""
        return min(m.utc for m in self.members)

    @property
    def local_time(self) -> _dt.datetime:
        """Clock reading of the earliest member [local time]."""
        return min(self.members, key=lambda m: m.utc).local_time

    @property
    def size(self) -> tuple:
        """(width, height) of the members [px]."""
        return (self.members[0].width, self.members[0].height)


def find_files(station: StationSpec, root: pathlib.Path) -> list:
    """Files of a station: its ``patterns`` (globs, ``**`` allowed) inside ``root / folder``.

    Raises
    ------
    CampaignError
        When the folder is missing or no file matches.
    """
    folder = pathlib.Path(station.folder)
    folder = folder if folder.is_absolute() else pathlib.Path(root) / folder
    if not folder.is_dir():
        raise CampaignError(f"{folder}: folder of station {station.name!r} not found (its folder = "
                            f"{station.folder!r}, relative to --images {root})")
    found = set()
    for pat in station.patterns:
        for p in glob.glob(glob.escape(str(folder)) + "/" + pat, recursive=True):
            if pathlib.Path(p).is_file():
                found.add(pathlib.Path(p).resolve())
    if not found:
        raise CampaignError(f"{folder}: no files match the patterns {station.patterns} of station "
                            f"{station.name!r} (its patterns)")
    return sorted(found)


def read_exif(path: pathlib.Path) -> dict:
    """The header fields ingest needs, without decoding the pixels (Pillow).

    Returns
    -------
    dict
        ``width``, ``height`` [px], ``mode``, ``datetime_original`` (str or None),
        ``subsec`` (str or None), ``exposure_s`` [s] (None when absent), ``make``, ``model``.

    Raises
    ------
    CampaignError
        When the file is not an image Pillow can open.
    """
    from PIL import Image, UnidentifiedImageError  # noqa: PLC0415

    try:
        with Image.open(path) as img:
            exif = img.getexif()
            sub = exif.get_ifd(_EXIF_IFD)
            w, h, mode = img.size[0], img.size[1], img.mode
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise CampaignError(f"{path}: not a readable image ({exc})") from None

    def text(v):
        if v is None:
            return None
        if isinstance(v, bytes):
            v = v.decode("ascii", "replace")
        v = str(v).strip("\x00 ").strip()
        return v or None

    exposure = sub.get(_TAG_EXPOSURE)
    try:
        exposure = float(exposure) if exposure is not None else None
    except (TypeError, ValueError, ZeroDivisionError):
        exposure = None
    if exposure is not None and not (exposure > 0.0 and exposure < 1e5):
        exposure = None
    return {
        "width": int(w), "height": int(h), "mode": mode,
        "datetime_original": text(sub.get(_TAG_ORIGINAL)),
        "subsec": text(sub.get(_TAG_SUBSEC)),
        "exposure_s": exposure,
        "make": text(exif.get(_TAG_MAKE)), "model": text(exif.get(_TAG_MODEL)),
    }


def filename_time(name: str, pattern: str) -> _dt.datetime:
    """The naive clock reading in a file name: the first place where ``pattern`` matches.

    Parameters
    ----------
    name : str
        File name (no folders) [-].
    pattern : str
        strptime pattern, e.g. ``"%Y-%m-%d-%H-%M-%S"`` [-].

    Raises
    ------
    ValueError
        When the pattern matches nowhere in ``name``.
    """
    import _strptime  # noqa: PLC0415  (the regex behind datetime.strptime)

    m = _strptime.TimeRE().compile(pattern).search(name)
    if m is None:
        raise ValueError(f"file name {name!r} does not contain a time of the pattern {pattern!r}")
    return _dt.datetime.strptime(m.group(0), pattern)


def _exif_time(value: str, subsec: str | None) -> _dt.datetime:
    t = _dt.datetime.strptime(value[:19], "%Y:%m:%d %H:%M:%S")
    if subsec and subsec.isdigit():
        t = t.replace(microsecond=int((subsec + "000000")[:6]))
    return t


def _localise(naive: _dt.datetime, tz: _dt.tzinfo) -> _dt.datetime:
    return naive.replace(tzinfo=tz)


def scan_station(campaign: Campaign, station: StationSpec, root: pathlib.Path) -> list:
    """Find, read the header of and time every file of a station.

    Returns
    -------
    list of SourceFile
        In time order.

    Raises
    ------
    CampaignError
        Missing folder, no file matched, an unreadable file, EXIF without a time, or a file
        name without a time of the pattern; the message names the file and the field.
    """
    tz = campaign.tzinfo
    source, pattern = campaign.time_source(station)
    folder = pathlib.Path(station.folder)
    folder = (folder if folder.is_absolute() else pathlib.Path(root) / folder).resolve()
    out = []
    for path in find_files(station, root):
        head = read_exif(path)
        if source == "exif":
            if head["datetime_original"] is None:
                raise CampaignError(
                    f"{path}: EXIF DateTimeOriginal missing, so the file has no time (frames.time_source = 'exif'; "
                    "use time_source = 'filename' with a filename_time pattern)")
            try:
                naive = _exif_time(head["datetime_original"], head["subsec"])
            except ValueError:
                raise CampaignError(f"{path}: EXIF DateTimeOriginal = {head['datetime_original']!r} is not "
                                    "'YYYY:MM:DD HH:MM:SS'") from None
        else:
            try:
                naive = filename_time(path.name, pattern)
            except ValueError as exc:
                raise CampaignError(f"{path}: {exc} (filename_time of station {station.name!r})") from None
        local = _localise(naive, tz)
        try:
            rel = path.relative_to(folder).as_posix()
        except ValueError:
            rel = path.name
        out.append(SourceFile(path=path, relative=rel, station=station.name, local_time=local,
                              utc=local.astimezone(_dt.timezone.utc), exposure_s=head["exposure_s"],
                              width=head["width"], height=head["height"], make=head["make"], model=head["model"]))
    out.sort(key=lambda f: (f.utc, f.relative))
    return out


def bracket_labels(n: int) -> tuple:
    """Labels of a bracket of ``n`` members sorted by exposure: ``low``, ``med``, ``high``."""
    if n == 1:
        return (None,)
    if n == 2:
        return ("low", "high")
    if n == 3:
        return ("low", "med", "high")
    return (None,) * n


def group_brackets(files: list, tolerance_s: float) -> list:
    """Group a station's files into frames (brackets) by time.

    Parameters
    ----------
    files : list of SourceFile
        One station's files.
    tolerance_s : float
        Largest time after a group's first file that still belongs to it [s].

    Returns
    -------
    list of Frame
        In time order.

    Raises
    ------
    CampaignError
        A bracket member without an EXIF exposure time, two members with the same exposure
        time, or members of different image sizes.
    """
    files = sorted(files, key=lambda f: (f.utc, f.relative))
    groups: list = []
    for f in files:
        if groups and (f.utc - groups[-1][0].utc).total_seconds() <= tolerance_s:
            groups[-1].append(f)
        else:
            groups.append([f])
    frames = []
    for g in groups:
        if len(g) > 1:
            for f in g:
                if f.exposure_s is None:
                    raise CampaignError(f"{f.path}: EXIF ExposureTime missing; every member of a bracket needs it "
                                        f"(bracket of {len(g)} files at {f.local_time.isoformat()})")
            sizes = {(f.width, f.height) for f in g}
            if len(sizes) > 1:
                desc = ", ".join(f"{f.path.name} {f.width}x{f.height}" for f in g)
                raise CampaignError(f"{g[0].path.parent}: bracket members of different image sizes ({desc}); "
                                    "members of one frame must have the same size")
            g = sorted(g, key=lambda f: f.exposure_s)
            for a, b in zip(g, g[1:]):
                if a.exposure_s == b.exposure_s:
                    raise CampaignError(
                        f"{b.path}: same exposure time {b.exposure_s:g} s as {a.path.name} within "
                        f"frames.bracket_tolerance_s = {tolerance_s:g} s; they are two frames, not one bracket "
                        "(lower bracket_tolerance_s)")
        frames.append(Frame(station=g[0].station, members=tuple(g), labels=bracket_labels(len(g))))
    frames.sort(key=lambda fr: fr.utc)
    return frames


def pair_frames(frames: dict, order: list, tolerance_s: float) -> tuple:
    """Match the frames of all stations by time.

    Parameters
    ----------
    frames : dict
        station name -> list of Frame (time order).
    order : list of str
        Station names; the first one's frames are matched against the others.
    tolerance_s : float
        Largest time difference of matched frames [s].

    Returns
    -------
    (list, dict)
        The matched sets (each a dict station -> Frame, in time order) and, per station, the
        frames left without partners.

    Raises
    ------
    CampaignError
        When the stations have no frame in common.
    """
    ref, others = order[0], order[1:]
    used = {s: set() for s in others}
    sets = []
    for fr in frames[ref]:
        match = {ref: fr}
        for s in others:
            best, best_dt = None, None
            for j, cand in enumerate(frames[s]):
                if j in used[s]:
                    continue
                dt = abs((cand.utc - fr.utc).total_seconds())
                if dt <= tolerance_s and (best_dt is None or dt < best_dt):
                    best, best_dt = j, dt
            if best is None:
                break
            match[s] = best
        if len(match) == len(order):
            for s in others:
                used[s].add(match[s])
                match[s] = frames[s][match[s]]
            sets.append(match)
    paired = {s: {id(m[s]) for m in sets} for s in order}
    dropped = {s: [f for f in frames[s] if id(f) not in paired[s]] for s in order}
    if not sets:
        def span(s):
            ts = [f.utc for f in frames[s]]
            return f"{s}: {len(ts)} frames {min(ts):%Y-%m-%dT%H:%M:%SZ} to {max(ts):%Y-%m-%dT%H:%M:%SZ}"
        raise CampaignError(
            "frames.pair_tolerance_s: the stations have no common time within "
            f"{tolerance_s:g} s ({'; '.join(span(s) for s in order)}); check time_zone and the clocks")
    return sets, dropped


def default_member(frame: Frame, default_exposure, origin: str = "default_exposure") -> int:
    """Index of the member the estimators read when there is no fused image.

    Parameters
    ----------
    frame : Frame
    default_exposure : {"low", "med", "high"} or int
        A label, or an index into the members sorted by exposure time (0 = shortest).

    Raises
    ------
    CampaignError
        When the frame has no such member.
    """
    n = len(frame.members)
    if n == 1:
        return 0
    if isinstance(default_exposure, int):
        if default_exposure >= n:
            raise CampaignError(f"{origin} = {default_exposure}: frame at {frame.local_time.isoformat()} of station "
                                f"{frame.station!r} has only {n} bracket members")
        return default_exposure
    if default_exposure == "low":
        return 0
    if default_exposure == "high":
        return n - 1
    if n % 2 == 1:
        return n // 2
    raise CampaignError(f"{origin} = 'med': frame at {frame.local_time.isoformat()} of station {frame.station!r} "
                        f"has {n} bracket members, no middle one; use 'low', 'high' or an index")
