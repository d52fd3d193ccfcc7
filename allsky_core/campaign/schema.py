"""Campaign files: TOML descriptions of real stations and where their images are.

A campaign file is validated on load by pydantic v2 models; unknown keys are
errors, and a bad file raises :class:`CampaignError` with one line per problem
that names the file, the field path, the value found and what was expected.
Layout and meaning of every key: ``docs/formats.md`` ("Campaign file").

Schema (TOML; keys marked * are required)
-----------------------------------------
``name``* (path-safe), ``description``, ``time_zone``* (IANA name such as
``"Asia/Singapore"``, a fixed offset ``"UTC+08:00"`` / ``"+0800"``, or ``"UTC"``),
``fuse`` (``"none"`` | ``"mertens"`` | ``"debevec"``), ``default_exposure``
(``"low"`` | ``"med"`` | ``"high"`` | member index), ``fused_format`` (``"jpeg"`` | ``"png"``),
``jpeg_quality``, ``fuse_strip_rows`` (Mertens strips of that many rows for tall frames, 0: one pass),
``fuse_resolution`` (``"working"``: members binned to the working resolution and fused there,
the default; ``"full"``: full-size fusion);
``[frames]`` time_source (``"exif"`` | ``"filename"``), filename_time (strptime pattern),
bracket_tolerance_s, pair_tolerance_s;
``[wind]`` speed_mps*, direction_deg* (absent: not measured);
``[[stations]]`` name*, folder*, patterns, latitude_deg/longitude_deg/altitude_m or
``[stations.offset]`` (from*, east_m, north_m, up_m), ``[stations.lens]`` (projection*,
fov_deg*), ``[stations.camera]`` (make, model), ``[stations.mount]`` (heading_deg*,
heading_sigma_deg*, tilt_deg, tilt_azimuth_deg, tilt_sigma_deg; absent: unknown),
time_source and filename_time (override ``[frames]`` for this station).
"""

from __future__ import annotations

import datetime as _dt
import pathlib
import re
import tomllib
import zoneinfo
from typing import Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, StrictBool, ValidationError, field_validator, model_validator

from allsky_core.errors import InputError
from allsky_core.lens import PROJECTIONS

__all__ = [
    "CampaignError",
    "Campaign",
    "StationSpec",
    "load_campaign",
    "parse_time_zone",
    "CAMPAIGNS_DIR",
    "STATION_NAME_PATTERN",
]

#: Directory of the built-in campaign files.
CAMPAIGNS_DIR = pathlib.Path(__file__).resolve().parents[2] / "scenes" / "campaigns"

#: A station (and campaign) name: a letter or digit, then letters, digits, ``_`` or ``-``;
#: never ``.`` or ``..`` or a path separator, so it is safe as a folder name.
STATION_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$"

_OFFSET_RE = re.compile(r"^(?:UTC|GMT)?\s*([+-])(\d{1,2})(?::?(\d{2}))?$", re.IGNORECASE)


class CampaignError(InputError):
    """A campaign file is unreadable or does not validate."""


def parse_time_zone(value: str) -> _dt.tzinfo:
    """The :class:`datetime.tzinfo` of a campaign's ``time_zone``.

    Parameters
    ----------
    value : str
        ``"UTC"`` (or ``"Z"``), a fixed offset (``"UTC+08:00"``, ``"+08:00"``, ``"-0530"``),
        or an IANA zone name (``"Asia/Singapore"``, read through :mod:`zoneinfo`) [-].

    Returns
    -------
    datetime.tzinfo

    Raises
    ------
    ValueError
        When ``value`` is none of these.
    """
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"expected an IANA time zone name, a UTC offset such as 'UTC+08:00', or 'UTC'; got {value!r}")
    v = value.strip()
    if v.upper() in ("UTC", "Z", "GMT"):
        return _dt.timezone.utc
    m = _OFFSET_RE.match(v)
    if m:
        sign, hh, mm = m.group(1), int(m.group(2)), int(m.group(3) or 0)
        if hh > 14 or mm >= 60:
            raise ValueError(f"UTC offset {value!r} out of range; expected -14:00 to +14:00")
        delta = _dt.timedelta(hours=hh, minutes=mm)
        return _dt.timezone(-delta if sign == "-" else delta)
    try:
        return zoneinfo.ZoneInfo(v)
    except (zoneinfo.ZoneInfoNotFoundError, ValueError):
        raise ValueError(
            f"unknown time zone {value!r}; expected an IANA name such as 'Asia/Singapore', "
            "a UTC offset such as 'UTC+08:00', or 'UTC'"
        ) from None


def _check_strptime(fmt: str) -> str:
    if not isinstance(fmt, str) or not fmt:
        raise ValueError(f"expected a strptime pattern such as '%Y-%m-%d-%H-%M-%S', got {fmt!r}")
    needed = ("%Y", "%m", "%d", "%H", "%M")
    missing = [d for d in needed if d not in fmt and not (d == "%Y" and "%y" in fmt)]
    if missing:
        raise ValueError(f"strptime pattern {fmt!r} lacks {', '.join(missing)}; it must give the date and time")
    import _strptime  # noqa: PLC0415  (the regex behind datetime.strptime)

    try:
        _strptime.TimeRE().compile(fmt)
    except (ValueError, KeyError, re.error) as exc:
        raise ValueError(f"strptime pattern {fmt!r} is not valid ({exc})") from None
    return fmt


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False,
                              populate_by_name=True)


class LensSpec(_Model):
    """Nominal lens of the data sheet."""

    projection: str
    fov_deg: float = Field(gt=0.0, le=360.0)

    @field_validator("projection")
    @classmethod
    def _known(cls, v):
        if v not in PROJECTIONS:
            raise ValueError(f"unknown projection {v!r}; expected one of {list(PROJECTIONS)}")
        return v


class CameraSpec(_Model):
    """Camera body (informative; EXIF ``Make``/``Model`` fill what is absent)."""

    make: Optional[str] = None
    model: Optional[str] = None


class MountSpec(_Model):
    """Nominal mount with its 1-sigma uncertainties [deg]; absent means unknown."""

    heading_deg: float = Field(ge=-360.0, le=360.0)
    heading_sigma_deg: float = Field(gt=0.0, le=180.0)
    tilt_deg: float = Field(0.0, ge=0.0, le=90.0)
    tilt_azimuth_deg: float = Field(0.0, ge=-360.0, le=360.0)
    tilt_sigma_deg: float = Field(1.0, gt=0.0, le=90.0)


class OffsetSpec(_Model):
    """Position as an offset from another station, in its local ENU frame [m]."""

    from_: str = Field(alias="from")
    east_m: float = Field(0.0, ge=-1e6, le=1e6)
    north_m: float = Field(0.0, ge=-1e6, le=1e6)
    up_m: float = Field(0.0, ge=-1e4, le=1e4)


class WindSpec(_Model):
    """Measured wind (meteorological direction: where it blows from)."""

    speed_mps: float = Field(ge=0.0, le=100.0)
    direction_deg: float = Field(ge=0.0, le=360.0)


TimeSource = Literal["exif", "filename"]


class FramesSpec(_Model):
    """How files become frames."""

    time_source: TimeSource = "exif"
    filename_time: Optional[str] = None
    bracket_tolerance_s: float = Field(2.0, ge=0.0, le=3600.0)
    pair_tolerance_s: float = Field(5.0, ge=0.0, le=3600.0)

    @field_validator("filename_time")
    @classmethod
    def _fmt(cls, v):
        return v if v is None else _check_strptime(v)

    @model_validator(mode="after")
    def _need_pattern(self):
        if self.time_source == "filename" and self.filename_time is None:
            raise ValueError("time_source = 'filename' needs filename_time (a strptime pattern)")
        return self


class StationSpec(_Model):
    """One real station."""

    name: str = Field(pattern=STATION_NAME_PATTERN)
    folder: str = Field(min_length=1)
    patterns: list[str] = Field(default_factory=lambda: ["*.jpg", "*.JPG", "*.jpeg", "*.png", "*.tif", "*.tiff"],
                                min_length=1)
    latitude_deg: Optional[float] = Field(None, ge=-90.0, le=90.0)
    longitude_deg: Optional[float] = Field(None, ge=-180.0, le=180.0)
    altitude_m: Optional[float] = Field(None, ge=-500.0, le=9000.0)
    offset: Optional[OffsetSpec] = None
    lens: LensSpec
    camera: Optional[CameraSpec] = None
    mount: Optional[MountSpec] = None
    time_source: Optional[TimeSource] = None
    filename_time: Optional[str] = None

    @field_validator("patterns")
    @classmethod
    def _patterns(cls, v):
        for p in v:
            if not p or p.startswith("/") or ".." in pathlib.PurePosixPath(p).parts:
                raise ValueError(f"pattern {p!r} must be a glob relative to the station folder (no '..')")
        return v

    @field_validator("filename_time")
    @classmethod
    def _fmt(cls, v):
        return v if v is None else _check_strptime(v)

    @model_validator(mode="after")
    def _position(self):
        absolute = [self.latitude_deg, self.longitude_deg, self.altitude_m]
        if self.offset is not None:
            if any(v is not None for v in absolute):
                raise ValueError("give either latitude_deg/longitude_deg/altitude_m or an offset, not both")
            if self.offset.from_ == self.name:
                raise ValueError(f"offset.from names the station itself ({self.name!r})")
        elif any(v is None for v in absolute):
            missing = [k for k, v in zip(("latitude_deg", "longitude_deg", "altitude_m"), absolute) if v is None]
            raise ValueError(f"position incomplete: {', '.join(missing)} missing (or give an offset from another station)")
        return self


class EstimateSpec(_Model):
    """``[estimate]``: the campaign's defaults for ``allsky estimate`` on its ingests (the command line
    overrides them); unset keys keep the pipeline's defaults."""

    #: Join two stations' sun headings with their relative heading from the same clouds
    #: (:func:`allsky_core.pipeline.calibrate.run_pair_heading`).
    pair_heading: Optional[StrictBool] = None

    def defaults(self) -> dict:
        """The keys set, as :class:`~allsky_core.pipeline.context.EstimateOptions` arguments."""
        return {k: v for k, v in self.model_dump().items() if v is not None}


class Campaign(_Model):
    """A validated campaign file."""

    name: str = Field(pattern=STATION_NAME_PATTERN)
    description: str = ""
    time_zone: str
    fuse: Literal["none", "mertens", "debevec"] = "none"
    default_exposure: Union[str, int] = "med"
    fused_format: Literal["jpeg", "png"] = "jpeg"
    jpeg_quality: int = Field(95, ge=80, le=100)
    #: Mertens fusion in strips of this many rows for tall frames (``allsky_core.campaign.brackets``); 0: one pass.
    fuse_strip_rows: int = Field(1024, ge=0)
    #: Where brackets are fused: ``"working"`` (the members binned to the estimate's working
    #: resolution, then fused; full-size sensors only) or ``"full"`` (every pixel, in strips).
    fuse_resolution: Literal["working", "full"] = "working"
    frames: FramesSpec = Field(default_factory=FramesSpec)
    wind: Optional[WindSpec] = None
    estimate: EstimateSpec = Field(default_factory=EstimateSpec)
    stations: list[StationSpec] = Field(min_length=1)

    @field_validator("time_zone")
    @classmethod
    def _tz(cls, v):
        parse_time_zone(v)
        return v

    @field_validator("default_exposure", mode="before")
    @classmethod
    def _index(cls, v):
        if isinstance(v, str) and v in ("low", "med", "high"):
            return v
        if isinstance(v, int) and not isinstance(v, bool) and v >= 0:
            return v
        raise ValueError("expected 'low', 'med', 'high' or a bracket member index (0 = shortest exposure)")

    @model_validator(mode="after")
    def _stations(self):
        names = [s.name for s in self.stations]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"stations: duplicate station names {dup}")
        for i, s in enumerate(self.stations):
            if s.offset is not None and s.offset.from_ not in names:
                raise ValueError(f"stations[{i}].offset.from: no station named {s.offset.from_!r}; have {names}")
            src = s.time_source or self.frames.time_source
            if src == "filename" and (s.filename_time or self.frames.filename_time) is None:
                raise ValueError(f"stations[{i}].filename_time: time_source is 'filename' but no strptime pattern given")
        self.positions()  # refuses offset cycles
        return self

    @property
    def tzinfo(self) -> _dt.tzinfo:
        """The campaign's time zone (the clocks of EXIF and file names)."""
        return parse_time_zone(self.time_zone)

    def station(self, name: str) -> StationSpec:
        """The station named ``name``."""
        for s in self.stations:
            if s.name == name:
                return s
        raise InputError(f"stations: no station named {name!r}")

    def time_source(self, station: StationSpec) -> tuple[str, str | None]:
        """``(time_source, filename_time)`` of a station, its own or the ``[frames]`` default."""
        return (station.time_source or self.frames.time_source,
                station.filename_time or self.frames.filename_time)

    def positions(self) -> dict:
        """Geodetic position of every station, offsets resolved through pymap3d (WGS-84).

        Returns
        -------
        dict
            name -> ``(latitude_deg [deg], longitude_deg [deg], altitude_m [m above sea level])``.

        Raises
        ------
        ValueError
            When offsets form a cycle.
        """
        import pymap3d  # noqa: PLC0415

        by_name = {s.name: s for s in self.stations}
        out: dict = {}

        def resolve(name, chain):
            if name in out:
                return out[name]
            if name in chain:
                raise ValueError(f"stations: offsets form a cycle {' -> '.join(chain + [name])}")
            s = by_name[name]
            if s.offset is None:
                out[name] = (float(s.latitude_deg), float(s.longitude_deg), float(s.altitude_m))
            else:
                lat0, lon0, h0 = resolve(s.offset.from_, chain + [name])
                lat, lon, h = pymap3d.enu2geodetic(s.offset.east_m, s.offset.north_m, s.offset.up_m, lat0, lon0, h0)
                out[name] = (float(lat), float(lon), float(h))
            return out[name]

        for n in by_name:
            resolve(n, [])
        return out


def _loc(parts) -> str:
    return ".".join(f"[{p}]" if isinstance(p, int) else str(p) for p in parts).replace(".[", "[")


def format_validation_error(exc: ValidationError, origin: str) -> str:
    """One line per problem: ``<file>: <field path> = <value>: <expectation>``, joined by ``; ``."""
    problems = []
    for err in exc.errors():
        loc = _loc(err["loc"]).replace("from_", "from")
        msg = err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        got = err.get("input")
        if err["type"] == "extra_forbidden":
            problems.append(f"{loc}: unknown key (check the spelling; unknown keys are not allowed)")
            continue
        if err["type"] == "missing":
            problems.append(f"{loc}: required field is missing")
            continue
        if err["type"] == "string_pattern_mismatch":
            msg = ("expected a path-safe name: a letter or digit, then letters, digits, '_' or '-' "
                   "(at most 64 characters; no '.', '..' or '/')")
        if not loc:
            problems.append(msg)
            continue
        shown = "" if isinstance(got, (dict, list)) else f" = {got!r}"
        problems.append(f"{loc}{shown}: {msg}")
    return f"{origin}: invalid campaign: " + "; ".join(problems)


def resolve_campaign_path(name) -> pathlib.Path:
    """Path of a campaign file, or of the built-in ``scenes/campaigns/<name>.toml``."""
    p = pathlib.Path(name)
    if p.suffix == ".toml" or p.exists():
        return p
    builtin = CAMPAIGNS_DIR / f"{name}.toml"
    if builtin.exists():
        return builtin
    have = sorted(x.stem for x in CAMPAIGNS_DIR.glob("*.toml"))
    raise CampaignError(f"campaign {str(name)!r}: no such file and no built-in campaign of that name (built-in: {have})")


def load_campaign(source) -> tuple[Campaign, pathlib.Path | None]:
    """Load and validate a campaign.

    Parameters
    ----------
    source : str, pathlib.Path or dict
        A TOML file, the name of a built-in campaign (``scenes/campaigns/<name>.toml``),
        or a dict with the structure of the file.

    Returns
    -------
    (Campaign, pathlib.Path or None)
        The campaign and the file it came from (None for a dict).

    Raises
    ------
    CampaignError
        Unreadable file, invalid TOML, or a field that does not validate; the message
        names the file, the field path, the value and what was expected.
    """
    if isinstance(source, dict):
        data, origin, path = source, "campaign dict", None
    else:
        path = resolve_campaign_path(source)
        origin = str(path)
        try:
            text = path.read_bytes().decode("utf-8")
        except FileNotFoundError:
            raise CampaignError(f"{path}: campaign file not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise CampaignError(f"{path}: cannot read the campaign file ({exc})") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise CampaignError(f"{path}: not a valid TOML file ({exc})") from None
    try:
        return Campaign.model_validate(data), path
    except ValidationError as exc:
        raise CampaignError(format_validation_error(exc, origin)) from None

