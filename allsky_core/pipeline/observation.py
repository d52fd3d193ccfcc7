"""What a field team knows about a rendered scene: the loader used by ``allsky estimate``.

The estimate pipeline receives a :class:`SceneObservation` and nothing else. It
is built by :func:`load_observation`, which opens only ``<station>/observation.json``
and the image files that each observation names; it refuses any path that leads
into a ``truth/`` folder or out of the station folder, and it never reads the
scene's ``scene.toml`` (which holds the true clouds). The estimators therefore
cannot reach the ground truth, whatever they do with the object they are given.

File layout: ``docs/formats.md`` ("Render directory", "observation.json").
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path, PurePosixPath

import numpy as np

from allsky_core.errors import InputError

from allsky_core.formats import OBSERVATION_FORMAT

#: Folder names the loader never enters.
FORBIDDEN_PARTS = ("truth",)


class NoObservationError(InputError):
    """A directory holds no ``<station>/observation.json``."""


@dataclasses.dataclass(frozen=True)
class FrameObservation:
    """One image of a station.

    Parameters
    ----------
    index : int
        Frame number, 0 for the first [-].
    utc : str
        Acquisition time, ISO 8601 with ``Z`` [UTC].
    image_name : str
        File name of the image relative to the station folder [-].
    image : ndarray of shape (H, W, 3), uint8
        The 8-bit sRGB image [-].
    """

    index: int
    utc: str
    image_name: str
    image: np.ndarray = dataclasses.field(repr=False, compare=False)


@dataclasses.dataclass(frozen=True)
class StationObservation:
    """Everything a field team knows about one station.

    Parameters
    ----------
    name : str
        Station name [-].
    latitude_deg, longitude_deg : float
        GPS position [deg].
    altitude_m : float
        GPS altitude above sea level [m].
    lens_spec : dict
        Nominal lens from the data sheet: ``projection``, ``fov_deg``, ``width``, ``height`` [-].
    wind : dict or None
        ``{"speed_mps": [m/s], "direction_deg": [deg]}`` (meteorological), None when unmeasured.
    frames : tuple of FrameObservation
        The images, in time order.
    """

    name: str
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    lens_spec: dict
    wind: dict | None
    frames: tuple

    @property
    def image_shape(self) -> tuple:
        """(H, W) of the first image [px]."""
        return tuple(self.frames[0].image.shape[:2])


@dataclasses.dataclass(frozen=True)
class SceneObservation:
    """All stations of one scene, as the estimators see it.

    Parameters
    ----------
    scene : str
        Scene name from the observations [-].
    stations : tuple of StationObservation
        Sorted by name; the first one is the ENU reference of the estimators.
    """

    scene: str
    stations: tuple

    @property
    def reference(self) -> StationObservation:
        """The station whose position is the origin of the estimators' ENU frame."""
        return self.stations[0]

    def station(self, name: str) -> StationObservation:
        for s in self.stations:
            if s.name == name:
                return s
        raise InputError(f"station: no station named {name!r}; have {[s.name for s in self.stations]}")

    def positions_enu_m(self) -> dict:
        """ENU position of each station relative to :attr:`reference` [m] (pymap3d, WGS-84)."""
        import pymap3d  # noqa: PLC0415

        ref = self.reference
        out = {}
        for s in self.stations:
            e, n, u = pymap3d.geodetic2enu(
                s.latitude_deg, s.longitude_deg, s.altitude_m,
                ref.latitude_deg, ref.longitude_deg, ref.altitude_m,
            )
            out[s.name] = np.array([float(e), float(n), float(u)])
        return out


def _safe_relative(name: str, field: str, path: Path) -> PurePosixPath:
    p = PurePosixPath(str(name).replace("\\", "/"))
    if p.is_absolute() or ".." in p.parts or not p.parts:
        raise InputError(f"{path}: {field} must be a file name inside the station folder, got {name!r}")
    if any(part.lower() in FORBIDDEN_PARTS for part in p.parts):
        raise InputError(f"{path}: {field} {name!r} points into truth/, which estimators may not read")
    return p


def read_image_uint8(path: Path) -> np.ndarray:
    """Read an 8-bit RGB image as a uint8 (H, W, 3) array."""
    try:
        from allsky_core.io import read_image  # noqa: PLC0415

        img = read_image(path)
    except ImportError:
        import imageio.v3 as iio  # noqa: PLC0415

        img = iio.imread(path)
    img = np.asarray(img)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] < 3:
        raise InputError(f"{path}: expected an RGB image, got shape {img.shape}")
    img = img[..., :3]
    if img.dtype != np.uint8:
        raise InputError(f"{path}: expected an 8-bit image, got dtype {img.dtype}")
    return np.ascontiguousarray(img)


def _finite(d: dict, key: str, path: Path) -> float:
    try:
        v = float(d[key])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{path}: position.{key} missing or not a number") from None
    if not math.isfinite(v):
        raise InputError(f"{path}: position.{key} must be finite, got {v!r}")
    return v


def load_station(station_dir: Path) -> StationObservation:
    """Read one ``<station>/observation.json`` and its images.

    Raises
    ------
    InputError
        When the file is not valid JSON, is not ``allsky-observation/1``, lacks a field,
        or names an image outside the station folder or inside ``truth/``.
    """
    station_dir = Path(station_dir)
    path = station_dir / "observation.json"
    from allsky_core.validation import read_observation_document  # noqa: PLC0415

    doc = read_observation_document(path)
    if not isinstance(doc, dict) or doc.get("format") != OBSERVATION_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise InputError(f"{path}: format must be {OBSERVATION_FORMAT!r}, got {got!r}")
    for key in ("position", "lens", "frames"):
        if key not in doc:
            raise InputError(f"{path}: missing field {key!r}")
    pos = doc["position"]
    lens = dict(doc["lens"])
    for key in ("projection", "fov_deg"):
        if key not in lens:
            raise InputError(f"{path}: lens.{key} missing (nominal lens specification)")
    if not doc["frames"]:
        raise InputError(f"{path}: frames is empty; expected at least one image")
    frames = []
    for i, fr in enumerate(doc["frames"]):
        if "image" not in fr or "utc" not in fr:
            raise InputError(f"{path}: frames[{i}] needs 'utc' and 'image'")
        rel = _safe_relative(fr["image"], f"frames[{i}].image", path)
        img = read_image_uint8(station_dir / Path(*rel.parts))
        frames.append(FrameObservation(i, str(fr["utc"]), str(rel), img))
    shapes = {f.image.shape for f in frames}
    if len(shapes) != 1:
        raise InputError(f"{path}: frames have different image shapes {sorted(shapes)}")
    wind = doc.get("wind")
    if wind is not None:
        wind = {"speed_mps": float(wind["speed_mps"]), "direction_deg": float(wind["direction_deg"])}
    h, w = frames[0].image.shape[:2]
    if (lens.get("width") is not None and lens["width"] != w) or (lens.get("height") is not None and lens["height"] != h):
        raise InputError(f"{path}: lens.width/height: {lens.get('width')}x{lens.get('height')}: "
                         f"expected the size of the images, {w}x{h} ({frames[0].image_name})")
    lens.setdefault("width", w)
    lens.setdefault("height", h)
    return StationObservation(
        name=str(doc.get("station", station_dir.name)),
        latitude_deg=_finite(pos, "latitude_deg", path),
        longitude_deg=_finite(pos, "longitude_deg", path),
        altitude_m=_finite(pos, "altitude_m", path),
        lens_spec=lens,
        wind=wind,
        frames=tuple(frames),
    )


def station_dirs(scene_dir: Path) -> list:
    """Station folders (those holding ``observation.json``) of a render directory, sorted."""
    scene_dir = Path(scene_dir)
    if not scene_dir.is_dir():
        raise NoObservationError(f"{scene_dir}: not a directory; expected a render directory")
    return sorted(
        p for p in scene_dir.iterdir()
        if p.is_dir() and p.name.lower() not in FORBIDDEN_PARTS and (p / "observation.json").is_file()
    )


def load_observation(scene_dir) -> SceneObservation:
    """Build the :class:`SceneObservation` of a render directory.

    Parameters
    ----------
    scene_dir : path
        Render directory with ``<station>/observation.json`` files (``docs/formats.md``).

    Raises
    ------
    NoObservationError
        When no station folder with ``observation.json`` exists.
    """
    dirs = station_dirs(scene_dir)
    if not dirs:
        raise NoObservationError(
            f"{scene_dir}: no station observations found; expected <station>/observation.json "
            "(render a scene first with `allsky render`)"
        )
    stations = tuple(load_station(d) for d in dirs)
    names = [s.name for s in stations]
    if len(set(names)) != len(names):
        raise InputError(f"{scene_dir}: duplicate station names {names}")
    scene = json.loads((dirs[0] / "observation.json").read_text(encoding="utf-8")).get("scene") or Path(scene_dir).name
    return SceneObservation(scene=str(scene), stations=stations)
