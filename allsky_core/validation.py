"""One validation layer for every file the project reads.

Each reader turns a file into plain Python data (:func:`read_json_file`,
:func:`read_toml_file`: missing, unreadable, not UTF-8 or malformed files
raise :class:`~allsky_core.errors.InputError` naming the file, line and
column) and checks it against a pydantic model (:func:`validate`), whose
errors become one :class:`InputError` of the form::

    renders/x/A/observation.json: lens.fov_deg: 'wide': expected a number

The same quality as the scene schema (``synth/scene.py``): the file, the
field path and the offending value are always named. Models here use
:class:`StrictModel` (unknown keys are errors, no silent type coercion, NaN
and inf refused); a new file format (e.g. a campaign file) declares its
model on top of it and calls :func:`read_json_file` / :func:`read_toml_file`
with ``model=``.

Names that become path components (scenes, stations, studies) must match
:data:`NAME_PATTERN` (:func:`check_name`): letters, digits, ``_`` and ``-``,
starting with a letter or digit, so ``.``, ``..`` and hidden names never
reach the file system.

Documents defined here: observation.json (:class:`Observation`),
estimates.json (:class:`Estimates`), truth.json (:class:`Truth`), score.json
(:class:`ScoreRecord` list) and the regression bounds (:class:`Bounds`).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import re
import tomllib
from pathlib import Path, PurePosixPath
from typing import Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from allsky_core.errors import InputError

__all__ = [
    "NAME_PATTERN",
    "StrictModel",
    "check_name",
    "format_validation_error",
    "validate",
    "read_json_file",
    "read_toml_file",
    "parse_utc",
    "Observation",
    "Estimates",
    "Truth",
    "ScoreRecord",
    "Bounds",
    "read_observation_document",
    "read_estimates_document",
    "read_truth_document",
    "read_bounds_document",
]

#: Names that become file or folder names: no dots, no separators, no hidden or dot-only forms.
NAME_PATTERN = r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}"
_NAME_RE = re.compile(NAME_PATTERN)

#: Largest image side any file may declare [px] (the scene schema's limit).
MAX_IMAGE_SIDE_PX = 16384


def check_name(value, field: str, where: str | None = None) -> str:
    """Return ``value`` if it is a safe path component (:data:`NAME_PATTERN`), else raise InputError."""
    if not isinstance(value, str) or not _NAME_RE.fullmatch(value):
        prefix = f"{where}: " if where else ""
        raise InputError(
            f"{prefix}{field}: {value!r}: expected a name of letters, digits, '_' and '-' starting with a "
            "letter or digit (at most 64 characters; no '.', '/' or spaces)"
        )
    return value


def _name_validator(v):
    if not isinstance(v, str) or not _NAME_RE.fullmatch(v):
        raise ValueError(
            "expected a name of letters, digits, '_' and '-' starting with a letter or digit "
            "(at most 64 characters; no '.', '/' or spaces)"
        )
    return v


# --------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------
_TYPE_WORDS = {
    "float_type": "expected a number",
    "float_parsing": "expected a number",
    "int_type": "expected an integer",
    "int_parsing": "expected an integer",
    "int_from_float": "expected an integer",
    "string_type": "expected a string",
    "bool_type": "expected true or false",
    "list_type": "expected a list",
    "tuple_type": "expected a list",
    "dict_type": "expected an object (a table)",
    "model_type": "expected an object (a table)",
    "model_attributes_type": "expected an object (a table)",
    "finite_number": "expected a finite number (not NaN or infinity)",
    "missing": "required field is missing",
    "extra_forbidden": "unknown key (check the spelling; unknown keys are not allowed)",
}


def _loc(parts) -> str:
    out = ""
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += ("." if out else "") + str(p)
    return out


def format_validation_error(exc: ValidationError, file, what: str | None = None) -> str:
    """One line per problem, ``{file}: {path}: {value!r}: {expected}``, joined by ``; ``."""
    lines = []
    for err in exc.errors(include_url=False):
        loc = _loc(err["loc"]) or (what or "<document>")
        typ = err["type"]
        msg = _TYPE_WORDS.get(typ)
        if msg is None:
            msg = err["msg"]
            if msg.startswith("Value error, "):
                msg = msg[len("Value error, "):]
            elif msg.startswith("Input should be"):
                msg = "expected" + msg[len("Input should be"):]
            if typ == "literal_error":
                msg = msg.replace("Input should be", "expected")
        if typ in ("missing", "extra_forbidden"):
            lines.append(f"{loc}: {msg}")
            continue
        got = err.get("input")
        if isinstance(got, (dict, list)):
            shown = f"<{type(got).__name__} of {len(got)}>"
        else:
            shown = repr(got)
            if len(shown) > 80:
                shown = shown[:77] + "..."
        lines.append(f"{loc}: {shown}: {msg}")
    return f"{file}: " + "; ".join(lines)


def validate(model: type[BaseModel], data, file, what: str | None = None):
    """Validate ``data`` against ``model``; an InputError names ``file``, the field path and the value."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise InputError(format_validation_error(exc, file, what)) from None


# --------------------------------------------------------------------------
# Readers
# --------------------------------------------------------------------------
def _read_text(path: Path, what: str) -> str:
    if not path.exists():
        raise InputError(f"{path}: {what} does not exist")
    if not path.is_file():
        raise InputError(f"{path}: {what} is not a regular file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: the {what} is not UTF-8 text (byte {exc.start}: {data[exc.start:exc.start + 1]!r})") \
            from None


def read_json_file(path, model: type[BaseModel] | None = None, what: str = "JSON file"):
    """Parse a JSON file (and validate it against ``model`` when given); InputError names what is wrong.

    Returns the parsed data (not the model instance), so callers keep working on plain dicts.
    """
    p = Path(path)
    text = _read_text(p, what)
    try:
        data = json.loads(text, parse_constant=_refuse_constant)
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}: malformed JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    except ValueError as exc:
        raise InputError(f"{p}: {exc}") from None
    if model is not None:
        validate(model, data, p)
    return data


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not valid JSON (write null for a missing value)")


def read_toml_file(path, model: type[BaseModel] | None = None, what: str = "TOML file"):
    """Parse a TOML file (and validate it against ``model`` when given); InputError names what is wrong."""
    p = Path(path)
    text = _read_text(p, what)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{p}: malformed TOML: {exc}") from None
    if model is not None:
        validate(model, data, p)
    return data


def parse_utc(value) -> _dt.datetime:
    """An ISO 8601 time (``2026-06-21T10:30:00Z``; no zone means UTC) as an aware UTC datetime."""
    if not isinstance(value, str):
        raise ValueError("expected an ISO 8601 UTC time such as '2026-06-21T10:30:00Z'")
    try:
        t = _dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError:
        raise ValueError("expected an ISO 8601 UTC time such as '2026-06-21T10:30:00Z'") from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=_dt.timezone.utc)
    return t.astimezone(_dt.timezone.utc)


def _relative_file(v, absolute_ok: bool = False):
    """A file named by an observation: inside the station folder (``absolute_ok``: or an absolute
    path, as an ingest references a campaign's originals), never through ``..``, never in truth/."""
    if not isinstance(v, str) or not v.strip():
        raise ValueError("expected a file name inside the station folder")
    p = PurePosixPath(v.replace("\\", "/"))
    absolute = p.is_absolute() or bool(re.match(r"^[A-Za-z]:", v))
    if (absolute and not absolute_ok) or ".." in p.parts or not p.parts:
        raise ValueError("expected a file name inside the station folder (no absolute path, no '..')"
                         if not absolute_ok else "expected a file name inside the station folder or an absolute "
                         "path, without '..'")
    if any(part.lower() == "truth" for part in p.parts):
        raise ValueError("points into truth/, which estimators may not read")
    return v


def _image_file(v):
    return _relative_file(v, absolute_ok=True)


# --------------------------------------------------------------------------
# Models
# --------------------------------------------------------------------------
class StrictModel(BaseModel):
    """Base of the file schemas: unknown keys refused, no type coercion, finite numbers only."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class _Open(BaseModel):
    """Like :class:`StrictModel` but extra keys are kept (documents that carry free diagnostics)."""

    model_config = ConfigDict(extra="allow", strict=True, allow_inf_nan=False)


_FISHEYE_FOV = (120.0, 200.0)
_PROJECTIONS = ("equidistant", "equisolid", "orthographic", "stereographic", "rectilinear", "polynomial")


def _check_fov(projection: str, fov: float) -> None:
    if projection == "rectilinear":
        if not 0.0 < fov < 160.0:
            raise ValueError(f"fov_deg: {fov!r}: out of range for rectilinear, expected 0 to 160 deg")
        return
    lo, hi = _FISHEYE_FOV
    if not lo <= fov <= hi:
        raise ValueError(f"fov_deg: {fov!r}: out of range for {projection}, expected {lo:g} to {hi:g} deg")
    if projection == "orthographic" and fov > 180.0:
        raise ValueError(f"fov_deg: {fov!r}: too wide for orthographic, expected at most 180 deg")


class ObsOffset(StrictModel):
    """Where an ingested position came from: an offset from another station [m]."""

    station: str = Field(min_length=1)
    east_m: float
    north_m: float
    up_m: float


class ObsPosition(StrictModel):
    latitude_deg: float = Field(ge=-90.0, le=90.0)
    longitude_deg: float = Field(ge=-180.0, le=180.0)
    altitude_m: float = Field(ge=-1000.0, le=10000.0)
    offset_from: Optional[ObsOffset] = None


class ObsLens(StrictModel):
    projection: str
    fov_deg: float
    width: Optional[int] = Field(None, ge=1, le=MAX_IMAGE_SIDE_PX)
    height: Optional[int] = Field(None, ge=1, le=MAX_IMAGE_SIDE_PX)
    k: Optional[list[float]] = Field(None, max_length=4)

    @field_validator("projection")
    @classmethod
    def _projection(cls, v):
        if v not in _PROJECTIONS:
            raise ValueError(f"unknown projection; expected one of {', '.join(_PROJECTIONS)}")
        return v

    @model_validator(mode="after")
    def _fov(self):
        _check_fov(self.projection, self.fov_deg)
        return self


class ObsWind(StrictModel):
    speed_mps: float = Field(ge=0.0, le=100.0)
    direction_deg: float = Field(ge=-360.0, le=360.0)


class ObsMount(StrictModel):
    """The nominal mount: its heading with sigma (tilt default level +- 1 deg), or no ``mount`` (unknown)."""

    heading_deg: float = Field(ge=-360.0, le=360.0)
    heading_sigma_deg: float = Field(ge=0.0, le=180.0)
    tilt_deg: float = Field(0.0, ge=0.0, le=90.0)
    tilt_azimuth_deg: float = Field(0.0, ge=-360.0, le=360.0)
    tilt_sigma_deg: float = Field(1.0, ge=0.0, le=90.0)


class ObsCamera(StrictModel):
    make: Optional[str] = None
    model: Optional[str] = None


class ObsBracket(StrictModel):
    image: str
    exposure_s: float = Field(gt=0.0, le=3600.0)
    label: Optional[str] = None
    utc: Optional[str] = None

    @field_validator("image")
    @classmethod
    def _image(cls, v):
        return _image_file(v)

    @field_validator("utc")
    @classmethod
    def _utc(cls, v):
        if v is not None:
            parse_utc(v)
        return v


class ObsFusion(StrictModel):
    method: Literal["mertens", "debevec"]
    format: Literal["jpeg", "png"]
    jpeg_quality: Optional[int] = Field(None, ge=1, le=100)
    resolution: Literal["full", "working"] = "full"
    strip_rows: Optional[int] = Field(None, ge=0)


class ObsFrame(StrictModel):
    utc: str
    image: str
    radiance: Optional[str] = None
    exposure_s: Optional[float] = Field(None, gt=0.0, le=3600.0)
    brackets: Optional[list[ObsBracket]] = None
    local_time: Optional[str] = None
    fusion: Optional[ObsFusion] = None
    default_exposure: Optional[Union[str, int]] = None
    binned: int = Field(1, ge=1, le=64)

    @field_validator("utc")
    @classmethod
    def _utc(cls, v):
        parse_utc(v)
        return v

    @field_validator("image", "radiance")
    @classmethod
    def _file(cls, v):
        return v if v is None else _image_file(v)

    @field_validator("local_time")
    @classmethod
    def _local(cls, v):
        if v is not None:
            try:
                _dt.datetime.fromisoformat(v)
            except ValueError:
                raise ValueError("expected an ISO 8601 local time such as '2026-06-21T12:30:00+02:00'") from None
        return v


class Observation(StrictModel):
    """``observation.json`` (``allsky-observation/1``, ``docs/formats.md``)."""

    format: Literal["allsky-observation/1"]
    scene: Optional[str] = None
    station: Optional[str] = Field(None, min_length=1, max_length=64)
    position: ObsPosition
    lens: ObsLens
    wind: Optional[ObsWind] = None
    frames: list[ObsFrame] = Field(min_length=1, max_length=100000)
    mount: Optional[ObsMount] = None
    camera: Optional[ObsCamera] = None
    obstacle_mask: Optional[str] = None
    campaign: Optional[str] = None
    time_zone: Optional[str] = None
    calibration_grid: Optional[dict] = None

    @field_validator("obstacle_mask")
    @classmethod
    def _mask(cls, v):
        return v if v is None else _relative_file(v)


def read_observation_document(path) -> dict:
    """Read and validate one ``observation.json``; returns the parsed dict."""
    p = Path(path)
    data = read_json_file(p, what="observation file")
    if isinstance(data, dict) and data.get("format") != "allsky-observation/1":
        raise InputError(f"{p}: format: {data.get('format')!r}: expected 'allsky-observation/1'")
    validate(Observation, data, p)
    return data


class EstimateRecord(_Open):
    estimator: str
    method: str
    quantity: Optional[str] = None
    station: str
    cloud: Optional[str] = None
    frame: int = Field(0, ge=0)
    pixel: Optional[list[float]] = Field(None, min_length=2, max_length=2)
    blob: Optional[list[list[float]]] = None
    status: Literal["ok", "failed"]
    reason: Optional[str] = None
    estimate: Optional[float] = None
    sigma: Optional[float] = Field(None, ge=0.0)
    ci95: Optional[list[Optional[float]]] = Field(None, min_length=2, max_length=2)
    sigma_source: Optional[str] = None
    diagnostics: Optional[dict] = None

    @model_validator(mode="after")
    def _ok_has_quantity(self):
        if self.status == "ok" and self.quantity is None:
            raise ValueError("quantity: a record with status 'ok' needs a quantity")
        return self


class Estimates(_Open):
    """``estimates.json`` (``allsky-estimates/1``)."""

    format: Literal["allsky-estimates/1"]
    records: list[EstimateRecord]
    reference_station: Optional[str] = None


def read_estimates_document(path) -> dict:
    p = Path(path)
    data = read_json_file(p, what="estimates file")
    if isinstance(data, dict) and data.get("format") != "allsky-estimates/1":
        raise InputError(f"{p}: format: {data.get('format')!r}: expected 'allsky-estimates/1'")
    validate(Estimates, data, p)
    return data


class TruthLens(_Open):
    projection: str
    width: int = Field(ge=1, le=MAX_IMAGE_SIDE_PX)
    height: int = Field(ge=1, le=MAX_IMAGE_SIDE_PX)


class TruthCamera(_Open):
    lens: TruthLens
    mount: dict


class TruthSun(_Open):
    zenith_deg: float
    azimuth_deg: float
    pixel: Optional[list[float]] = Field(None, min_length=2, max_length=2)


class TruthCloud(_Open):
    id: int
    base_altitude_m: float
    top_altitude_m: float
    width_m: float = Field(gt=0.0)


class TruthFrame(_Open):
    utc: str
    arrays: Optional[str] = None
    sun: TruthSun
    cloud_fraction: Optional[dict] = None
    clouds: list[TruthCloud]

    @field_validator("arrays")
    @classmethod
    def _file(cls, v):
        return v if v is None else _relative_file(v)


class Truth(_Open):
    """``truth/truth.json`` (``allsky-truth/1``)."""

    format: Literal["allsky-truth/1"]
    camera: TruthCamera
    position_enu_m: list[float] = Field(min_length=3, max_length=3)
    frames: list[TruthFrame] = Field(min_length=1)


def read_truth_document(path) -> dict:
    p = Path(path)
    data = read_json_file(p, what="truth file")
    if isinstance(data, dict) and data.get("format") != "allsky-truth/1":
        raise InputError(f"{p}: format: {data.get('format')!r}: expected 'allsky-truth/1'")
    validate(Truth, data, p)
    return data


class ScoreRecord(_Open):
    """One record of ``score.json``."""

    estimator: str
    method: str
    quantity: Optional[str] = None
    station: str
    status: str
    estimate: Optional[float] = None
    truth: Optional[float] = None
    error: Optional[float] = None


class BoundEntry(StrictModel):
    case: str
    estimator: str
    method: str
    quantity: str
    statistic: str
    min_ok: int = Field(1, ge=0)
    measured_ok: Optional[int] = Field(None, ge=0)
    measured: Optional[float] = None
    max: Optional[float] = None
    goal: Optional[float] = None
    over_goal: Optional[bool] = None


class _BoundNote(_Open):
    case: str
    estimator: str
    method: str
    quantity: str


class Bounds(StrictModel):
    """``renders/reference/bounds.toml`` (written by ``allsky regress --update-bounds``)."""

    margin: Optional[float] = Field(None, gt=0.0)
    floor: Optional[dict[str, float]] = None
    bound: list[BoundEntry] = Field(default_factory=list)
    over_goal: list[_BoundNote] = Field(default_factory=list)
    failing: list[_BoundNote] = Field(default_factory=list)


def read_bounds_document(path) -> dict:
    """Read and validate a bounds file; returns the parsed dict."""
    return read_toml_file(Path(path), model=Bounds, what="bounds file")


def available_memory_bytes() -> int | None:
    """Memory this process can still use [bytes]: MemAvailable, capped by a cgroup limit; None if unknown."""
    avail = None
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        avail = None
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            raw = Path(path).read_text().strip()
        except OSError:
            continue
        if raw.isdigit() and int(raw) < 2**60:
            avail = min(avail, int(raw)) if avail is not None else int(raw)
    return avail


def check_memory(need_bytes: float, what: str, hint: str) -> None:
    """Refuse a job whose estimated memory exceeds what this machine has available."""
    avail = available_memory_bytes()
    limit = os.environ.get("ALLSKY_MEMORY_LIMIT_BYTES")
    if limit and limit.isdigit():
        avail = min(avail, int(limit)) if avail is not None else int(limit)
    if avail is not None and need_bytes > avail:
        raise InputError(f"{what} needs about {need_bytes / 2**30:.1f} GiB of memory; this machine has "
                         f"{avail / 2**30:.1f} GiB available: {hint}")


def environment_flag(name: str) -> bool:
    """True when the environment variable ``name`` is set to a true value."""
    return os.environ.get(name, "").strip().lower() in ("1", "true", "yes", "on")
