"""Atomic file writers and checked readers for renders.

Every writer produces its bytes in memory (or in a temporary file) and moves
them into place with :func:`os.replace`, so a reader never sees a half
written file: after a crash there is either the old file, the new file, or a
hidden ``.<name>.*.tmp`` sibling, never a truncated ``<name>``.

Byte-for-byte determinism: PNG, JPEG, JSON and NPZ files written from the
same data are identical (no timestamps, no software tags, fixed zip dates),
so render directories can be compared with ``cmp`` in regression tests.

Readers raise :class:`ReadError` subclasses of
:class:`allsky_core.errors.InputError` whose message names the file and what
was wrong (missing, corrupt, not an image, unexpected shape).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import json
import math
import os
import re
import shutil
import tempfile
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from allsky_core.errors import ImageShapeError, InputError

__all__ = [
    "ReadError",
    "ImageReadError",
    "JSONReadError",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_png",
    "atomic_write_jpeg",
    "atomic_write_image",
    "atomic_write_exr",
    "atomic_write_figure",
    "atomic_write_json",
    "atomic_write_npz",
    "atomic_directory",
    "output_lock",
    "clean_leftovers",
    "check_replaceable",
    "normalize_output_path",
    "output_verb",
    "write_output_marker",
    "OUTPUT_MARKER",
    "encode_png",
    "encode_jpeg",
    "to_jsonable",
    "read_image",
    "read_exr",
    "read_json",
    "read_npz",
]

#: Fixed modification time of every member of an NPZ archive (the zip epoch).
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)


# --------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------
class ReadError(InputError):
    """A file is missing, unreadable or does not hold what was expected."""


class ImageReadError(ReadError):
    """An image file is missing, corrupt, not an image, or of unexpected shape."""


class JSONReadError(ReadError):
    """A JSON file is missing or malformed."""


# --------------------------------------------------------------------------
# Atomic primitives
# --------------------------------------------------------------------------
def _umask_mode(mode: int = 0o666) -> int:
    """Return ``mode`` with the process umask applied (what ``open`` would give)."""
    umask = os.umask(0)
    os.umask(umask)
    return mode & ~umask


def fsync_directory(directory: Path) -> None:
    """Flush a directory entry to disk where the platform supports it."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def _atomic_path(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary sibling path of ``path``; move it onto ``path`` on success.

    The temporary file lives in the same directory (same file system), so
    :func:`os.replace` is atomic. On any exception the temporary file is
    removed and the exception propagates; ``path`` is left untouched.

    Parameters
    ----------
    path : path-like
        Final file path. Its parent directory must exist.
    suffix : str
        Suffix of the temporary name (some encoders choose the format from it).
    """
    final = Path(path)
    parent = final.parent if str(final.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"cannot write {final}: directory {parent} does not exist")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=suffix, dir=parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    fsync_directory(parent)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary sibling + ``os.replace``).

    Parameters
    ----------
    path : path-like
        Destination file; its directory must exist.
    data : bytes
        File content.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    final = Path(path)
    with _atomic_path(final) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    return final


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically (``\\n`` line endings)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


# --------------------------------------------------------------------------
# Images
# --------------------------------------------------------------------------
def _check_uint8_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    """Return ``image`` as a C-contiguous uint8 (H, W) or (H, W, 3) array, or raise."""
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ImageShapeError(
            f"{name} must be uint8 (convert floats to 8 bit first), got dtype {arr.dtype}"
        )
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)):
        raise ImageShapeError(f"{name} must have shape (H, W) or (H, W, 3), got {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ImageShapeError(f"{name} must not be empty, got shape {arr.shape}")
    return np.ascontiguousarray(arr)


def encode_png(image: np.ndarray, compress_level: int = 6) -> bytes:
    """Encode an 8-bit image as PNG bytes without metadata.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3) or (H, W), uint8
        sRGB-encoded (or grey) image [DN].
    compress_level : int
        zlib level 0-9 (file size only; pixels are lossless).

    Returns
    -------
    bytes
        PNG stream with IHDR/IDAT/IEND only: identical input gives identical bytes.
    """
    from PIL import Image  # noqa: PLC0415

    arr = _check_uint8_image(image)
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG", compress_level=int(compress_level), optimize=False)
    return buf.getvalue()


def encode_jpeg(image: np.ndarray, quality: int = 95) -> bytes:
    """Encode an 8-bit image as baseline JPEG bytes (no EXIF, 4:2:0 chroma).

    Parameters
    ----------
    image : ndarray of shape (H, W, 3) or (H, W), uint8
        sRGB-encoded image [DN].
    quality : int
        JPEG quality 1-100 (libjpeg scale).
    """
    from PIL import Image  # noqa: PLC0415

    q = int(quality)
    if not 1 <= q <= 100:
        raise InputError(f"jpeg quality must be in 1..100, got {quality!r}")
    arr = _check_uint8_image(image)
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="JPEG", quality=q, optimize=False, progressive=False)
    return buf.getvalue()


def atomic_write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write an 8-bit RGB (or grey) image as PNG, atomically and deterministically.

    Parameters
    ----------
    path : path-like
        Destination ``.png`` file.
    image : ndarray of shape (H, W, 3) or (H, W), uint8
        Image [DN].
    """
    return atomic_write_bytes(path, encode_png(image))


def atomic_write_jpeg(path: str | os.PathLike, image: np.ndarray, quality: int = 95) -> Path:
    """Write an 8-bit RGB image as JPEG (``quality`` 1-100), atomically."""
    return atomic_write_bytes(path, encode_jpeg(image, quality))


def atomic_write_image(
    path: str | os.PathLike, image: np.ndarray, format: str | None = None, jpeg_quality: int = 95
) -> Path:
    """Write an 8-bit image as PNG or JPEG, chosen by ``format`` or the file suffix.

    Parameters
    ----------
    path : path-like
        Destination file (``.png``, ``.jpg`` or ``.jpeg`` when ``format`` is None).
    image : ndarray of shape (H, W, 3), uint8
        Image [DN].
    format : {"png", "jpeg", "jpg"} or None
        Encoder; None picks it from the suffix.
    jpeg_quality : int
        JPEG quality 1-100 (ignored for PNG).
    """
    fmt = (format or Path(path).suffix.lstrip(".")).lower()
    if fmt == "png":
        return atomic_write_png(path, image)
    if fmt in ("jpeg", "jpg"):
        return atomic_write_jpeg(path, image, jpeg_quality)
    raise InputError(f"image format must be 'png' or 'jpeg' (for {path}), got {fmt!r}")


def atomic_write_figure(fig, path: str | os.PathLike, **savefig_kw) -> Path:
    """Save a matplotlib figure atomically (rendered in memory, then moved into place)."""
    final = Path(path)
    fmt = savefig_kw.pop("format", None) or final.suffix.lstrip(".") or "png"
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, **savefig_kw)
    return atomic_write_bytes(final, buf.getvalue())


def atomic_write_exr(path: str | os.PathLike, radiance: np.ndarray) -> Path:
    """Write linear RGB radiance as a float32, ZIP-compressed OpenEXR file, atomically.

    Parameters
    ----------
    path : path-like
        Destination ``.exr`` file.
    radiance : ndarray of shape (H, W, 3), float
        Linear radiance (any consistent unit; the renderer's is
        W m^-2 sr^-1 per RGB channel). Stored as float32; NaN and inf are
        stored as they are.
    """
    import OpenEXR  # noqa: PLC0415

    arr = np.asarray(radiance)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ImageShapeError(f"radiance must have shape (H, W, 3), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise ImageShapeError(f"radiance must be a float array, got dtype {arr.dtype}")
    rgb = np.ascontiguousarray(arr, dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    final = Path(path)
    with _atomic_path(final, suffix=".exr") as tmp:
        OpenEXR.File(header, {"RGB": rgb}).write(str(tmp))
    return final


# --------------------------------------------------------------------------
# JSON and NPZ
# --------------------------------------------------------------------------
def to_jsonable(obj: Any) -> Any:
    """Convert ``obj`` to plain JSON types: NaN/inf -> None, numpy -> Python, Path -> str,
    datetime -> ``2026-06-21T10:30:00Z`` (UTC; naive datetimes are taken as UTC).

    Mappings become dicts with string keys, tuples/sets/arrays become lists.
    Raises :class:`InputError` naming the type for anything else.
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)) and not isinstance(obj, np.bool_):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return [to_jsonable(v) for v in sorted(obj)]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, _dt.datetime):  # UTC, ISO 8601 with Z (naive datetimes are UTC)
        if obj.tzinfo is not None:
            obj = obj.astimezone(_dt.timezone.utc).replace(tzinfo=None)
        return obj.isoformat().replace("+00:00", "") + "Z"
    if isinstance(obj, _dt.date):
        return obj.isoformat()
    if hasattr(obj, "model_dump"):  # pydantic models
        return to_jsonable(obj.model_dump(mode="json"))
    raise InputError(f"cannot write {type(obj).__name__} to JSON: {obj!r:.80}")


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as JSON (sorted keys, indent 2, NaN -> null, trailing newline), atomically.

    Parameters
    ----------
    path : path-like
        Destination ``.json`` file.
    obj : JSON-like
        Dicts, lists, numbers, strings, numpy scalars/arrays (see :func:`to_jsonable`).
    """
    text = json.dumps(to_jsonable(obj), sort_keys=True, indent=2, allow_nan=False, ensure_ascii=False)
    return atomic_write_text(path, text + "\n")


def atomic_write_npz(path: str | os.PathLike, **arrays: np.ndarray) -> Path:
    """Write arrays to a compressed ``.npz`` archive, atomically and deterministically.

    Same layout as :func:`numpy.savez_compressed` (readable by :func:`numpy.load`)
    but every member carries the fixed date 1980-01-01, so identical arrays give
    identical bytes. Object arrays are refused (they would need pickle).

    Parameters
    ----------
    path : path-like
        Destination ``.npz`` file.
    **arrays : ndarray
        Member name -> array.
    """
    if not arrays:
        raise InputError(f"no arrays given for {path}")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for name in sorted(arrays):
            arr = np.asanyarray(arrays[name])
            if arr.dtype.hasobject:
                raise InputError(f"array {name!r} for {path} has dtype object; NPZ needs plain dtypes")
            member = io.BytesIO()
            np.lib.format.write_array(member, arr, allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getvalue(), compress_type=zipfile.ZIP_DEFLATED, compresslevel=6)
    return atomic_write_bytes(path, buf.getvalue())


# --------------------------------------------------------------------------
# Directories
# --------------------------------------------------------------------------
#: Marker file written last into a finished output directory (``{"format": ..., "verb": ...}``).
OUTPUT_MARKER = ".allsky-output.json"
OUTPUT_MARKER_FORMAT = "allsky-output/1"


def output_verb(directory: str | os.PathLike) -> str | None:
    """The verb whose complete output ``directory`` is (its :data:`OUTPUT_MARKER`), else None."""
    marker = Path(directory) / OUTPUT_MARKER
    try:
        doc = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if isinstance(doc, dict) and doc.get("format") == OUTPUT_MARKER_FORMAT and isinstance(doc.get("verb"), str):
        return doc["verb"]
    return None


def write_output_marker(directory: str | os.PathLike, verb: str) -> Path:
    """Mark ``directory`` as a complete output of ``verb`` (deterministic bytes, written atomically)."""
    return atomic_write_json(Path(directory) / OUTPUT_MARKER, {"format": OUTPUT_MARKER_FORMAT, "verb": verb})


def normalize_output_path(path: str | os.PathLike, what: str = "--out") -> Path:
    """``path`` made absolute with ``.`` and ``..`` resolved lexically; refuses the root, the current
    directory and its parents (replacing them would take the caller's working tree with them)."""
    raw = os.fspath(path)
    if not raw or not raw.strip():
        raise InputError(f"{what}: {raw!r}: expected a directory path")
    if "\x00" in raw:
        raise InputError(f"{what}: {raw!r}: the path holds a NUL character")
    final = Path(os.path.normpath(os.path.abspath(raw)))
    if final.parent == final:
        raise InputError(f"{what}: {raw!r}: refusing to write to the file-system root")
    cwd = Path(os.path.normpath(os.getcwd()))
    if final == cwd or final in cwd.parents:
        raise InputError(f"{what}: {raw!r} is the current directory or one of its parents; "
                         "give a new folder such as renders/<name>")
    return final


def _is_empty_dir(path: Path) -> bool:
    try:
        return path.is_dir() and not any(path.iterdir())
    except OSError:
        return False


def check_replaceable(final: Path, verb: str, force: bool = False, what: str = "--out") -> None:
    """Refuse to replace ``final`` unless it is absent, empty, or a complete output of ``verb``."""
    if not final.exists() and not final.is_symlink():
        return
    if final.is_symlink() or not final.is_dir():
        raise InputError(f"{what}: {final} exists and is not a directory; choose another {what}")
    if force or _is_empty_dir(final):
        return
    found = output_verb(final)
    if found == verb:
        return
    kind = f"the output of `allsky {found}`" if found else f"not a previous `allsky {verb}` output (no {OUTPUT_MARKER})"
    raise InputError(f"{what}: {final} already exists and is {kind}; its files would be replaced. "
                     f"Choose another {what}, empty or remove it, or pass --force to replace it")


class _FileLock:
    """An exclusive advisory lock on ``<parent>/.<name>.lock`` (released by the kernel if the owner dies)."""

    def __init__(self, target: Path):
        self.target = target
        parent = target.parent if str(target.parent) else Path(".")
        self.path = parent / f".{target.name}.lock"
        self.fd: int | None = None

    def __enter__(self):
        import fcntl  # noqa: PLC0415

        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                owner = os.read(fd, 32).decode("ascii", "replace").strip()
            except OSError:
                owner = ""
            os.close(fd)
            raise InputError(f"{self.target}: another allsky run{f' (pid {owner})' if owner else ''} is writing "
                             "it; wait for it to finish or choose another output") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self.fd = fd
        return self

    def __exit__(self, *exc):
        with contextlib.suppress(OSError):
            self.path.unlink()
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None
        return False


def output_lock(target: str | os.PathLike):
    """A lock that keeps two runs from writing ``target`` at the same time (a file or a directory)."""
    return _FileLock(Path(target))


def clean_leftovers(final: str | os.PathLike) -> list[Path]:
    """Remove what killed runs left next to ``final``: ``.<name>.tmp-*`` folders, ``.<name>.*.tmp``
    files and ``.<name>.old-*`` backups. A backup whose output is missing (killed during the swap)
    is moved back instead. Call it while holding :func:`output_lock` on ``final``."""
    final = Path(final)
    parent = final.parent if str(final.parent) else Path(".")
    if not parent.is_dir():
        return []
    removed = []
    prefix = f".{final.name}."
    olds = []
    for p in sorted(parent.iterdir()):
        name = p.name
        if not name.startswith(prefix):
            continue
        rest = name[len(prefix):]
        if re.fullmatch(r"old-[a-z0-9_]{8}", rest) and p.is_dir():
            olds.append(p)
        elif (re.fullmatch(r"tmp-[a-z0-9_]{8}", rest) and p.is_dir()) \
                or (re.fullmatch(r"[a-z0-9_]{8}\.(tmp|exr)", rest) and p.is_file()):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    p.unlink()
            removed.append(p)
    if olds and not final.exists():
        os.replace(olds[-1], final)
        olds = olds[:-1]
    for p in olds:
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


@contextlib.contextmanager
def atomic_directory(final_path: str | os.PathLike, *, verb: str | None = None, force: bool = False,
                     what: str = "--out") -> Iterator[Path]:
    """Build a directory under a temporary sibling name and rename it into place.

    On normal exit of the ``with`` block the temporary directory replaces
    ``final_path``; an existing directory there is first moved aside to a
    hidden sibling and removed only after the new one is in place (it is
    moved back if the rename fails). On an exception the temporary directory
    is removed, ``final_path`` is left as it was, and the exception propagates.

    Concurrent runs into one ``final_path`` are refused (a lock next to it),
    and leftovers of killed runs are cleaned first (:func:`clean_leftovers`).

    Parameters
    ----------
    final_path : path-like
        The directory to create or replace. Its parent is created if missing.
    verb : str, optional
        The ``allsky`` verb writing it. Then ``final_path`` is replaced only
        when it is absent, empty or a complete previous output of the same
        verb (its :data:`OUTPUT_MARKER`, written last), unless ``force``; and
        the new directory gets the marker.
    force : bool
        Replace whatever directory is there.
    what : str
        How the path is named in error messages (``--out``).

    Yields
    ------
    pathlib.Path
        The temporary directory to write into (same parent, hidden name).
    """
    final = Path(final_path)
    if final.exists() and not final.is_dir():
        raise InputError(f"cannot replace {final} with a directory: it exists and is not a directory")
    if verb is not None:
        check_replaceable(final, verb, force, what)
    parent = final.parent if str(final.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    with output_lock(final):
        clean_leftovers(final)
        if verb is not None:
            check_replaceable(final, verb, force, what)
        tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.tmp-", dir=parent))
        try:
            yield tmp
            if verb is not None:
                write_output_marker(tmp, verb)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        os.chmod(tmp, _umask_mode(0o777))
        backup: Path | None = None
        try:
            if final.exists():
                backup = Path(tempfile.mkdtemp(prefix=f".{final.name}.old-", dir=parent))
                backup.rmdir()  # only the unique name is wanted
                os.replace(final, backup)
            os.replace(tmp, final)
        except BaseException:
            if backup is not None and backup.exists() and not final.exists():
                os.replace(backup, final)
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if backup is not None:
            shutil.rmtree(backup, ignore_errors=True)
        fsync_directory(parent)


# --------------------------------------------------------------------------
# Readers
# --------------------------------------------------------------------------
def _require_file(path: Path, error: type[ReadError], what: str) -> None:
    """Raise ``error`` naming ``path`` when it is missing or not a regular file."""
    if not path.exists():
        raise error(f"{what} {path} does not exist")
    if not path.is_file():
        raise error(f"{what} {path} is not a regular file")


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an 8-bit RGB image (PNG, JPEG, ...) as a uint8 (H, W, 3) array.

    Palette images are expanded and an alpha channel is dropped; grey,
    16-bit and float images are refused (estimators need 8-bit colour).

    Parameters
    ----------
    path : path-like
        Image file.

    Returns
    -------
    ndarray of shape (H, W, 3), uint8
        sRGB-encoded image [DN], row 0 at the top.

    Raises
    ------
    ImageReadError
        The file is missing, corrupt, not an image, or not 8-bit RGB.
    """
    from PIL import Image, UnidentifiedImageError  # noqa: PLC0415

    p = Path(path)
    _require_file(p, ImageReadError, "image file")
    try:
        with Image.open(p) as img:
            raw_modes = {getattr(t, "args", None) if not isinstance(t, tuple) else t[3] for t in (img.tile or [])}
            if any(isinstance(m, str) and ";16" in m for m in raw_modes) or img.mode.startswith(("I", "F")):
                raise ImageReadError(
                    f"image file {p} has 16 or more bits per channel ({img.mode}, "
                    f"{img.size[0]}x{img.size[1]}); expected 8-bit RGB"
                )
            img.load()
            mode = img.mode
            if mode == "P":
                img = img.convert("RGBA" if "transparency" in img.info else "RGB")
                mode = img.mode
            if mode == "RGBA":
                img = img.convert("RGB")
                mode = "RGB"
            if mode != "RGB":
                raise ImageReadError(
                    f"image file {p} has mode {mode!r} ({img.size[0]}x{img.size[1]}); expected 8-bit RGB"
                )
            arr = np.asarray(img, dtype=np.uint8).copy()
    except ImageReadError:
        raise
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise ImageReadError(f"image file {p} is corrupt or not an image: {exc}") from exc
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.dtype != np.uint8:
        raise ImageReadError(f"image file {p} decoded to shape {arr.shape} {arr.dtype}; expected (H, W, 3) uint8")
    return arr


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read an RGB OpenEXR file as linear float32 (H, W, 3).

    Parameters
    ----------
    path : path-like
        ``.exr`` file with R, G and B channels (half or float).

    Returns
    -------
    ndarray of shape (H, W, 3), float32
        Linear radiance, in the unit it was written with.

    Raises
    ------
    ImageReadError
        The file is missing, not an EXR file, or lacks R, G, B channels.
    """
    import OpenEXR  # noqa: PLC0415

    p = Path(path)
    _require_file(p, ImageReadError, "EXR file")
    if not OpenEXR.isOpenExrFile(str(p)):
        raise ImageReadError(f"EXR file {p} is not an OpenEXR file")
    try:
        channels = OpenEXR.File(str(p), separate_channels=True).channels()
        missing = [c for c in "RGB" if c not in channels]
        if missing:
            raise ImageReadError(
                f"EXR file {p} lacks channel(s) {missing}; has {sorted(channels)}"
            )
        rgb = np.stack([np.asarray(channels[c].pixels, dtype=np.float32) for c in "RGB"], axis=-1)
    except ImageReadError:
        raise
    except Exception as exc:  # OpenEXR raises plain RuntimeError on corrupt data
        raise ImageReadError(f"EXR file {p} is corrupt: {exc}") from exc
    if rgb.ndim != 3:
        raise ImageReadError(f"EXR file {p} decoded to shape {rgb.shape}; expected (H, W, 3)")
    return np.ascontiguousarray(rgb)


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file.

    Raises
    ------
    JSONReadError
        The file is missing, not UTF-8, or not valid JSON (line and column named).
    """
    p = Path(path)
    _require_file(p, JSONReadError, "JSON file")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise JSONReadError(f"JSON file {p} is not UTF-8 text: {exc}") from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise JSONReadError(
            f"JSON file {p} is malformed at line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from exc


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read all arrays of an ``.npz`` archive into a dict (no pickle).

    Raises
    ------
    ReadError
        The file is missing or not a valid NPZ archive.
    """
    p = Path(path)
    _require_file(p, ReadError, "NPZ file")
    try:
        with np.load(p, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ReadError(f"NPZ file {p} is corrupt or not an NPZ archive: {exc}") from exc
