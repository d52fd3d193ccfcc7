"""What a field team knows about a rendered scene: the loader used by ``allsky estimate``.

The estimate pipeline receives a :class:`SceneObservation` and nothing else. It
is built by :func:`load_observation`, which opens only ``<station>/observation.json``
and the image files that each observation names; it refuses any path that leads
into a ``truth/`` folder or out of the station folder, and it never reads the
scene's ``scene.toml`` (which holds the true clouds). The estimators therefore
cannot reach the ground truth, whatever they do with the object they are given.

The same loader reads the observation directories written by ``allsky ingest`` for a real
campaign: their optional fields (``mount``, ``camera``, per-frame ``exposure_s``, ``brackets``
and ``local_time``, ``obstacle_mask``, ``campaign``) are exposed on the dataclasses below, and
their image paths may be absolute (the campaign's originals, referenced where they lie).
Each frame's default ``image`` is read when the observation is loaded; bracket members and
the obstacle mask only on demand (:meth:`FrameObservation.load_brackets`,
:meth:`StationObservation.load_obstacle_mask`).

8-bit conversion: 8-bit images are read as they are; 16-bit PNG and TIFF images are scaled
to 8 bit once, here (:func:`scale_to_uint8`: ``round(x * 255 / 65535)``, the whole range,
not the high byte).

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
class BracketMember:
    """One exposure of a frame's bracket (not loaded until asked for).

    Parameters
    ----------
    image_name : str
        Path as written in ``observation.json``: relative to the station folder, or absolute [-].
    path : pathlib.Path
        The file [-].
    exposure_s : float
        Exposure time [s].
    label : str or None
        ``low``, ``med`` or ``high`` where the bracket names it [-].
    """

    image_name: str
    path: Path
    exposure_s: float
    label: str | None = None

    def load(self) -> np.ndarray:
        """The member's image, (H, W, 3) uint8 (16-bit files scaled, see :func:`scale_to_uint8`)."""
        return read_image_uint8(self.path)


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
        File name of the image relative to the station folder (or an absolute path) [-].
    image : ndarray of shape (H, W, 3), uint8
        The 8-bit sRGB image the estimators read [-].
    exposure_s : float or None
        Exposure time of ``image`` [s]; None when unknown or when ``image`` is fused.
    brackets : tuple of BracketMember
        The exposure bracket of this moment, shortest exposure first; empty when none.
    local_time : str or None
        The camera clock's reading, ISO 8601 with its UTC offset [local time].
    binned : int
        ``image`` is the full frame binned by this factor (an ingest that fused the bracket at the
        working resolution, ``observation.json`` ``frames[].binned``); 1: full size [-].
    """

    index: int
    utc: str
    image_name: str
    image: np.ndarray = dataclasses.field(repr=False, compare=False)
    exposure_s: float | None = None
    brackets: tuple = ()
    local_time: str | None = None
    binned: int = 1

    def load_brackets(self) -> list:
        """The bracket's member images with their exposure times, read now.

        Returns
        -------
        list of (ndarray of shape (H, W, 3) uint8, float)
            ``(image [DN], exposure_s [s])`` per member, shortest exposure first; empty when
            the frame has no bracket. Each call reads the files again (nothing is cached).
        """
        return [(m.load(), m.exposure_s) for m in self.brackets]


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
    mount : dict or None
        Nominal mount ``heading_deg``, ``heading_sigma_deg``, ``tilt_deg``, ``tilt_azimuth_deg``,
        ``tilt_sigma_deg`` [deg]; None when unknown.
    camera : dict or None
        ``{"make", "model"}`` of the camera body; None when not given.
    obstacle_mask_name : str or None
        The station's static obstacle mask (255 = obstacle) as named in ``observation.json``.
    campaign : str or None
        Name of the campaign the station belongs to (ingested data) [-].
    directory : pathlib.Path or None
        The station folder [-].
    """

    name: str
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    lens_spec: dict
    wind: dict | None
    frames: tuple
    mount: dict | None = None
    camera: dict | None = None
    obstacle_mask_name: str | None = None
    campaign: str | None = None
    directory: Path | None = dataclasses.field(default=None, compare=False)

    def load_obstacle_mask(self) -> np.ndarray | None:
        """The static obstacle mask, (H, W) bool (True = obstacle, from 255); None when absent.

        Raises
        ------
        InputError
            When the mask's size differs from the images'.
        """
        if self.obstacle_mask_name is None:
            return None
        p = Path(self.obstacle_mask_name)
        path = p if p.is_absolute() else Path(self.directory) / p
        from PIL import Image  # noqa: PLC0415

        try:
            with Image.open(path) as img:
                arr = np.asarray(img.convert("L"))
        except OSError as exc:
            raise InputError(f"{path}: obstacle_mask is not a readable image ({exc})") from None
        if arr.shape != self.image_shape:
            raise InputError(f"{path}: obstacle_mask is {arr.shape[1]}x{arr.shape[0]} px, the images "
                             f"{self.image_shape[1]}x{self.image_shape[0]} px")
        return arr >= 128

    @property
    def binned(self) -> int:
        """The binning factor of the station's frames (1: full size) [-]."""
        return int(self.frames[0].binned)

    @property
    def image_shape(self) -> tuple:
        """(H, W) of the full-size frames [px] (the lens's size where the frames are binned)."""
        if self.binned > 1:
            return int(self.lens_spec["height"]), int(self.lens_spec["width"])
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


def _image_path(name, field: str, path: Path, station_dir: Path) -> tuple:
    """``(name as written, file path)`` of an image: inside the station folder, or absolute."""
    if not isinstance(name, str) or not name:
        raise InputError(f"{path}: {field} must be a file name, got {name!r}")
    if Path(name).is_absolute():
        parts = PurePosixPath(name.replace("\\", "/")).parts
        if ".." in parts:
            raise InputError(f"{path}: {field} {name!r}: an absolute path may not contain '..'")
        if any(part.lower() in FORBIDDEN_PARTS for part in parts):
            raise InputError(f"{path}: {field} {name!r} points into truth/, which estimators may not read")
        return name, Path(name)
    rel = _safe_relative(name, field, path)
    return str(rel), station_dir / Path(*rel.parts)


def scale_to_uint8(arr: np.ndarray) -> np.ndarray:
    """Scale a 16-bit (or 8-bit) image to uint8 over its whole range.

    Parameters
    ----------
    arr : ndarray, uint16 or uint8
        Image [DN], 0-65535 or 0-255.

    Returns
    -------
    ndarray, uint8
        ``round(x * 255 / 65535)`` for uint16 (not the high byte, ``x >> 8``); uint8 unchanged.
    """
    arr = np.asarray(arr)
    if arr.dtype == np.uint8:
        return arr
    if arr.dtype != np.uint16:
        raise InputError(f"expected an 8- or 16-bit image, got dtype {arr.dtype}")
    return ((arr.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)


def _bit_depth(path: Path) -> int:
    """Bits per sample of a PNG or TIFF file from its header (8 for anything else)."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".png":
            with open(path, "rb") as fh:
                head = fh.read(26)
            if len(head) == 26 and head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
                return int(head[24])
        elif suffix in (".tif", ".tiff"):
            from PIL import Image  # noqa: PLC0415

            with Image.open(path) as img:
                bits = img.tag_v2.get(258, (8,))
            bits = bits if isinstance(bits, tuple) else (bits,)
            return int(max(bits))
    except (OSError, ValueError, AttributeError):
        return 8
    return 8


def _read_16bit(path: Path) -> np.ndarray:
    import cv2  # noqa: PLC0415

    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise InputError(f"{path}: not a readable 16-bit image")
    if arr.ndim != 3 or arr.shape[2] < 3:
        raise InputError(f"image file {path} is a grey 16-bit image; expected colour (RGB): the cloud "
                         "segmentations need the colour channels")
    return scale_to_uint8(arr[..., :3][..., ::-1])


def read_image_uint8(path: Path) -> np.ndarray:
    """Read an RGB image as a uint8 (H, W, 3) array.

    8-bit JPEG, PNG and TIFF files are read as they are (Pillow, through
    :func:`allsky_core.io.read_image`); 16-bit PNG and TIFF files are read with OpenCV and
    scaled by :func:`scale_to_uint8`; grey images (8 or 16 bit) are refused.
    """
    path = Path(path)
    if _bit_depth(path) == 16:
        img = _read_16bit(path)
    else:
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


def load_station(station_dir: Path, frames=None) -> StationObservation:
    """Read one ``<station>/observation.json`` and its images.

    ``frames``: indices into the file's frame list to load (a time series reads a few at a
    time, :mod:`allsky_core.pipeline.series`); they become frames ``0, 1, ...`` in that order.
    None (default) loads every frame.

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
    wanted = range(len(doc["frames"])) if frames is None else [int(i) for i in frames]
    for i in wanted:
        if not 0 <= i < len(doc["frames"]):
            raise InputError(f"{path}: no frame {i}; the file has {len(doc['frames'])} frames")
    selected = frames
    frames = []
    for j, i in enumerate(wanted):
        fr = doc["frames"][i]
        if not isinstance(fr, dict) or "image" not in fr or "utc" not in fr:
            raise InputError(f"{path}: frames[{i}] needs 'utc' and 'image'")
        name, file = _image_path(fr["image"], f"frames[{i}].image", path, station_dir)
        img = read_image_uint8(file)
        binned = _binned(fr, i, path, lens, img)
        frames.append(FrameObservation(
            j if selected is not None else i, str(fr["utc"]), name, img,
            exposure_s=_optional_seconds(fr, "exposure_s", f"frames[{i}]", path),
            brackets=_brackets(fr.get("brackets"), i, path, station_dir),
            local_time=None if fr.get("local_time") is None else str(fr["local_time"]),
            binned=binned,
        ))
    shapes = {f.image.shape for f in frames}
    if len(shapes) != 1:
        raise InputError(f"{path}: frames have different image shapes {sorted(shapes)}")
    if frames[0].binned > 1:  # the lens keeps the full size; the images are its binned frames
        return _station(doc, station_dir, path, lens, frames)
    h, w = frames[0].image.shape[:2]
    if (lens.get("width") is not None and lens["width"] != w) or (lens.get("height") is not None and lens["height"] != h):
        raise InputError(f"{path}: lens.width/height: {lens.get('width')}x{lens.get('height')}: "
                         f"expected the size of the images, {w}x{h} ({frames[0].image_name})")
    lens.setdefault("width", w)
    lens.setdefault("height", h)
    return _station(doc, station_dir, path, lens, frames)


def _binned(fr: dict, i: int, path: Path, lens: dict, img: np.ndarray) -> int:
    """A frame's ``binned`` factor, checked against the lens's full size and the image's."""
    b = fr.get("binned", 1)
    if isinstance(b, bool) or not isinstance(b, int) or b < 1:
        raise InputError(f"{path}: frames[{i}].binned must be an integer >= 1, got {b!r}")
    if b == 1:
        return 1
    if lens.get("width") is None or lens.get("height") is None:
        raise InputError(f"{path}: frames[{i}].binned = {b} needs lens.width and lens.height (the full size)")
    want = (int(lens["height"]) // b, int(lens["width"]) // b)
    if tuple(img.shape[:2]) != want:
        raise InputError(f"{path}: frames[{i}].image is {img.shape[1]}x{img.shape[0]} px; binned x{b} from "
                         f"lens {lens['width']}x{lens['height']} it must be {want[1]}x{want[0]} px")
    return b


def _station(doc: dict, station_dir: Path, path: Path, lens: dict, frames: list) -> "StationObservation":
    pos = doc["position"]
    if len({f.binned for f in frames}) != 1:
        raise InputError(f"{path}: frames[].binned differ between frames; one station's frames have one size")
    wind = doc.get("wind")
    if wind is not None:
        wind = {"speed_mps": float(wind["speed_mps"]), "direction_deg": float(wind["direction_deg"])}
    mask = doc.get("obstacle_mask")
    if mask is not None:
        mask, _ = _image_path(mask, "obstacle_mask", path, station_dir)
    camera = doc.get("camera")
    if camera is not None:
        if not isinstance(camera, dict):
            raise InputError(f"{path}: camera must be an object {{make, model}}, got {camera!r}")
        camera = {k: (None if camera.get(k) is None else str(camera[k])) for k in ("make", "model")}
    return StationObservation(
        name=str(doc.get("station", station_dir.name)),
        latitude_deg=_finite(pos, "latitude_deg", path),
        longitude_deg=_finite(pos, "longitude_deg", path),
        altitude_m=_finite(pos, "altitude_m", path),
        lens_spec=lens,
        wind=wind,
        frames=tuple(frames),
        mount=_mount(doc.get("mount"), path),
        camera=camera,
        obstacle_mask_name=mask,
        campaign=None if doc.get("campaign") is None else str(doc["campaign"]),
        directory=station_dir,
    )


#: Keys of an observation's ``mount`` [deg].
MOUNT_KEYS = ("heading_deg", "heading_sigma_deg", "tilt_deg", "tilt_azimuth_deg", "tilt_sigma_deg")

#: A mount that gives only its heading is taken as levelled to the thesis's +-1 deg [deg].
MOUNT_DEFAULTS = {"tilt_deg": 0.0, "tilt_azimuth_deg": 0.0, "tilt_sigma_deg": 1.0}


def _mount(mount, path: Path) -> dict | None:
    if mount is None:
        return None
    if not isinstance(mount, dict):
        raise InputError(f"{path}: mount must be an object with {list(MOUNT_KEYS)} or null, got {mount!r}")
    out = {}
    for key in MOUNT_KEYS:
        if key in MOUNT_DEFAULTS and key not in mount:
            out[key] = MOUNT_DEFAULTS[key]
            continue
        try:
            v = float(mount[key])
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{path}: mount.{key} missing or not a number [deg], got {mount.get(key)!r}") from None
        if not math.isfinite(v):
            raise InputError(f"{path}: mount.{key} must be finite, got {v!r}")
        out[key] = v
    return out


def _optional_seconds(d: dict, key: str, where: str, path: Path) -> float | None:
    if d.get(key) is None:
        return None
    try:
        v = float(d[key])
    except (TypeError, ValueError):
        v = float("nan")
    if not (math.isfinite(v) and v > 0.0):
        raise InputError(f"{path}: {where}.{key} must be a positive exposure time [s], got {d[key]!r}")
    return v


def _brackets(items, i: int, path: Path, station_dir: Path) -> tuple:
    if items is None:
        return ()
    if not isinstance(items, list):
        raise InputError(f"{path}: frames[{i}].brackets must be a list, got {type(items).__name__}")
    out = []
    for j, m in enumerate(items):
        where = f"frames[{i}].brackets[{j}]"
        if not isinstance(m, dict) or "image" not in m or m.get("exposure_s") is None:
            raise InputError(f"{path}: {where} needs 'image' and 'exposure_s'")
        name, file = _image_path(m["image"], f"{where}.image", path, station_dir)
        out.append(BracketMember(name, file, _optional_seconds(m, "exposure_s", where, path),
                                 None if m.get("label") is None else str(m["label"])))
    return tuple(sorted(out, key=lambda m: m.exposure_s))


def station_dirs(scene_dir: Path) -> list:
    """Station folders (those holding ``observation.json``) of a render directory, sorted."""
    scene_dir = Path(scene_dir)
    if not scene_dir.is_dir():
        raise NoObservationError(f"{scene_dir}: not a directory; expected a render directory")
    return sorted(
        p for p in scene_dir.iterdir()
        if p.is_dir() and p.name.lower() not in FORBIDDEN_PARTS and (p / "observation.json").is_file()
    )


def load_observation(scene_dir, frames: dict | None = None) -> SceneObservation:
    """Build the :class:`SceneObservation` of a render directory.

    Parameters
    ----------
    scene_dir : path
        Render directory with ``<station>/observation.json`` files (``docs/formats.md``).
    frames : dict, optional
        Station folder name -> frame indices to load (see :func:`load_station`); stations not
        named are left out. None loads every station and frame.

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
    if frames is not None:
        dirs = [d for d in dirs if d.name in frames]
        if not dirs:
            raise NoObservationError(f"{scene_dir}: none of the stations {sorted(frames)} has an observation.json")
    stations = tuple(load_station(d, None if frames is None else frames[d.name]) for d in dirs)
    names = [s.name for s in stations]
    if len(set(names)) != len(names):
        raise InputError(f"{scene_dir}: duplicate station names {names}")
    scene = json.loads((dirs[0] / "observation.json").read_text(encoding="utf-8")).get("scene") or Path(scene_dir).name
    return SceneObservation(scene=str(scene), stations=stations)
