"""``allsky calibrate DIR [--out JSON] [--method auto|grid|sun_track|thesis]``: calibrate each station.

Reads only ``observation.json`` and the 8-bit images of each station (never
``truth/``). The kind of calibration follows from the data:

* several frames whose SPA sun directions span at least
  :data:`SUN_TRACK_MIN_SPREAD_DEG`: a sun track
  (:func:`allsky_core.calibration.calibrate_sun_track`); frames closer in time
  (e.g. a study's two frames 60 s apart) go to ``auto_calibrate`` together
  (``extra_frames``), each verified sun adding to the heading and tilt;
* one frame showing the marker grid: grid calibration
  (:func:`allsky_core.calibration.calibrate_grid`); the grid's layout is the
  field team's known set-up, read from ``observation.json``'s
  ``calibration_grid`` when present, otherwise the thesis's (4 cm spacing,
  30 cm above the lens, 31 x 31 markers of 6 mm radius);
* otherwise one sky image: :func:`allsky_core.calibration.auto_calibrate`.

Writes ``<station>/calibration.json`` (or ``--out`` for a single station) and
prints a summary.
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Sequence

import numpy as np

from allsky_core.errors import AllskyError, InputError


#: Smallest angle the sun must move over the frames for a sun-track calibration [deg].
SUN_TRACK_MIN_SPREAD_DEG = 10.0


def _stations(root: pathlib.Path):
    if (root / "observation.json").is_file():
        return [root]
    found = sorted(p.parent for p in root.glob("*/observation.json"))
    if not found:
        raise InputError(f"{root}: no observation.json here or in its station folders")
    return found


def _mount_prior(obs, where):
    from allsky_core.calibration import MountPrior

    m = obs.get("mount")
    if m is None:
        return None
    try:
        return MountPrior.from_dict(m)
    except TypeError as exc:
        raise InputError(f"{where}: mount: {exc}") from exc
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from exc


def calibrate_station(station_dir: pathlib.Path, method: str = "auto"):
    """Calibrate one station folder; returns a :class:`~allsky_core.calibration.Calibration`.

    Parameters
    ----------
    station_dir : path
        Folder with ``observation.json`` and the images it names.
    method : {"auto", "grid", "sun_track", "thesis"}
        ``auto``: a sun track when the frames' sun directions span
        :data:`SUN_TRACK_MIN_SPREAD_DEG`, else one sky image (with the other frames as extra
        sun observations); never a marker grid. ``grid``: only where ``observation.json`` has
        ``calibration_grid``; a sky photo is refused. ``sun_track``, ``thesis``: those methods.
        The optional ``mount`` of ``observation.json`` (``heading_deg``, ``heading_sigma_deg``,
        ``tilt_deg``, ``tilt_azimuth_deg``, ``tilt_sigma_deg``) is the mount prior; without it the
        heading is unknown unless the sun gives it.
    """
    from allsky_core.calibration import (GridLayout, auto_calibrate, calibrate_grid, calibrate_sun_track,
                                         detect_image_circle, thesis_calibration)
    from allsky_core.pipeline.observation import read_image_uint8 as read_image
    from allsky_core.validation import read_observation_document

    if method not in ("auto", "grid", "sun_track", "thesis"):
        raise InputError(f"--method: expected auto, grid, sun_track or thesis, got {method!r}")
    where = station_dir / "observation.json"
    obs = read_observation_document(where)
    spec, pos, frames = obs["lens"], obs["position"], obs["frames"]
    if not frames:
        raise InputError(f"{where}: 'frames' is empty")
    prior = _mount_prior(obs, where)
    images = FullSizeFrames(station_dir, frames, where)
    h, w = images[0].shape[:2]
    if spec.get("width", w) != w or spec.get("height", h) != h:
        raise InputError(f"{station_dir / 'observation.json'}: lens.width/height: {spec.get('width')}x"
                         f"{spec.get('height')}: expected the size of the images, {w}x{h}")
    spec = {**spec, "width": w, "height": h}
    utc = [f["utc"] for f in frames]
    lat, lon, alt = pos["latitude_deg"], pos["longitude_deg"], pos["altitude_m"]
    if method == "grid":
        if not isinstance(obs.get("calibration_grid"), dict):
            raise InputError(f"{where}: --method grid needs 'calibration_grid' (the grid's layout) in "
                             "observation.json; this station has none (a sky photo?)")
        return calibrate_grid(images[0], spec, GridLayout.from_dict(obs["calibration_grid"]))
    if method == "thesis":
        from allsky_core.calibration import Calibration
        from allsky_core.camera import Camera, Mount
        from allsky_core.lens import Lens

        # The thesis's lens (equidistant, 180 deg over the image circle, no correction kept in the
        # file) on the detected image circle; the heading is the prior's, else unknown.
        circle = detect_image_circle(images[0])
        tc = thesis_calibration(circle.points_px[circle.inliers], int(spec["width"]), int(spec["height"]),
                                heading_deg=0.0 if prior is None else prior.heading_deg)
        lens = Lens.from_fov("equidistant", 180.0, tc.circle_radius_px, int(spec["width"]), int(spec["height"]),
                             tc.circle_cx, tc.circle_cy)
        known = prior is not None
        cov = np.full((4, 4), np.nan)
        cov[3, 3] = prior.heading_sigma_deg ** 2 if known else np.inf
        return Calibration(Camera(lens, Mount(heading_deg=tc.heading_deg % 360.0)), "thesis",
                           ("cx", "cy", "f_px", "heading_deg"),
                           np.array([lens.cx, lens.cy, lens.f_px, tc.heading_deg % 360.0]), cov, np.zeros((0, 2)),
                           float("nan"), float("nan"),
                           {"heading_known": known, "heading_source": "mount prior" if known else "unknown",
                            "correction_factor": tc.correction_factor})
    if method == "sun_track":
        return calibrate_sun_track(images, utc, spec, lat, lon, alt)
    if len(images) > 1:
        # A sun track needs the sun to move across the sky; frames minutes apart (the study renders)
        # only add sun observations to the zero-click calibration.
        from allsky_core.calibration import sun_direction_enu

        d = sun_direction_enu(utc, lat, lon, alt)
        spread = math.degrees(math.acos(float(np.clip(np.min(d @ d[0]), -1.0, 1.0))))
        if spread >= SUN_TRACK_MIN_SPREAD_DEG:
            return calibrate_sun_track(images, utc, spec, lat, lon, alt)
    # the extra frames one at a time, as the calibration asks for them
    extra = ((images[k], utc[k]) for k in range(1, len(images)))
    return auto_calibrate(images[0], spec, utc[0], lat, lon, alt, extra_frames=extra,
                          mount_prior=prior, require_heading=False)


class FullSizeFrames(Sequence):
    """A station's frames at full size (:func:`full_size_image`), read when asked for.

    A day of frames at a real sensor's size does not fit in memory (24 MP is 72 MB a frame, and a
    binned frame is fused again at full size when read), so the calibrations get the frames as a
    sequence that reads each one on access and keeps only the first (the single-image methods use
    it): a sun track or the extra frames of ``auto`` hold one frame at a time. A frame whose size
    differs from the first is an :class:`~allsky_core.errors.InputError` naming it.
    """

    def __init__(self, station_dir: pathlib.Path, frames: list, where):
        self.station_dir, self.frames, self.where = pathlib.Path(station_dir), list(frames), where
        self._first = full_size_image(self.station_dir, self.frames[0], where)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        k = range(len(self))[i]
        if k == 0:
            return self._first
        im = full_size_image(self.station_dir, self.frames[k], self.where)
        if im.shape != self._first.shape:
            raise InputError(f"{self.where}: frames[{k}] ({self.frames[k].get('image')}): image of shape "
                             f"{im.shape}, expected the first frame's {self._first.shape} (one camera, one size)")
        return im


def full_size_image(station_dir: pathlib.Path, frame: dict, where) -> np.ndarray:
    """A frame's image at full size: its ``image``, or, for a frame fused binned at ingest
    (``binned > 1``), its bracket fused again at full size (the method and strips of its ``fusion``,
    through its JPEG quality when ``fusion.format`` is JPEG: the pixels that ``allsky ingest
    --full-fusion`` writes), so that the calibration sees every pixel of the rim and the sun."""
    from allsky_core.pipeline.observation import read_image_uint8 as read_image  # noqa: PLC0415

    if int(frame.get("binned", 1)) <= 1:
        return read_image(station_dir / frame["image"])
    from allsky_core.campaign.brackets import MERTENS_STRIP_ROWS, fuse_bracket  # noqa: PLC0415

    members = frame.get("brackets") or []
    fusion = frame.get("fusion") or {}
    if len(members) < 2 or fusion.get("method") not in ("mertens", "debevec"):
        raise InputError(f"{where}: a frame binned x{frame['binned']} needs its bracket members and fusion method "
                         "to calibrate at full size (brackets, fusion.method)")
    images = [read_image(station_dir / m["image"]) for m in members]
    rows = fusion.get("strip_rows", MERTENS_STRIP_ROWS)
    fused = fuse_bracket(fusion["method"], images, [m["exposure_s"] for m in members], strip_rows=rows)
    del images
    if fusion.get("format") != "jpeg":
        return fused
    # the pixels a full-size ingest would have written: its JPEG, read back
    import tempfile  # noqa: PLC0415

    from allsky_core.io import encode_jpeg  # noqa: PLC0415

    data = encode_jpeg(fused, int(fusion.get("jpeg_quality") or 95))
    del fused
    with tempfile.TemporaryDirectory(prefix="allsky_calibrate_") as tmp:
        path = pathlib.Path(tmp) / "fused.jpg"
        path.write_bytes(data)
        del data
        return read_image(path)


def _summary(name, cal) -> str:
    cam = cal.camera
    se = cal.standard_errors
    lines = [f"{name}: {cal.method}, projection {cam.lens.projection}, reprojection RMSE {cal.rmse_px:.3f} px"]
    if "heading_deg" in cal.parameter_names:
        sh = se["heading_deg"]
        if cal.heading_known:
            lines.append(f"  heading {cam.mount.heading_deg:.2f} +- {sh:.2f} deg (known: "
                         f"{cal.diagnostics.get('heading_source', cal.method)})")
        else:
            lines.append("  heading unknown (no sun and no mount prior in observation.json)")
    for key in cal.parameter_names:
        lines.append(f"  {key:16s} {cal.values[key]:12.5f} +- {se[key]:.5f}")
    return "\n".join(lines)


def run(args) -> int:
    root = pathlib.Path(args.dir)
    if not root.exists():
        raise FileNotFoundError(f"{root}: no such directory")
    stations = _stations(root)
    if args.out and len(stations) > 1:
        raise InputError(f"--out: {root} holds {len(stations)} stations; omit --out to write one file per station")
    # All or nothing: every station is calibrated before the first file is written; the files are
    # then written under temporary names and renamed into place together.
    from allsky_core.pipeline.observation import read_image_uint8 as read_image  # noqa: PLC0415
    from allsky_core.validation import read_observation_document  # noqa: PLC0415

    method = getattr(args, "method", None) or "auto"

    for sdir in stations:  # every file checked before the first (slow) calibration
        obs = read_observation_document(sdir / "observation.json")
        for f in obs["frames"]:
            h, w = read_image(sdir / f["image"]).shape[:2]
            lens = obs["lens"]
            b = int(f.get("binned", 1))
            if b > 1 and lens.get("width") and lens.get("height"):
                if (h, w) != (int(lens["height"]) // b, int(lens["width"]) // b):
                    raise InputError(f"{sdir / 'observation.json'}: {f['image']}: {w}x{h} px is not lens "
                                     f"{lens['width']}x{lens['height']} binned x{b}")
                continue
            if lens.get("width", w) != w or lens.get("height", h) != h:
                raise InputError(f"{sdir / 'observation.json'}: lens.width/height: {lens.get('width')}x"
                                 f"{lens.get('height')}: expected the size of the images, {w}x{h} ({f['image']})")
    results = []
    for sdir in stations:
        try:
            cal = calibrate_station(sdir, method)
        except AllskyError as exc:
            raise type(exc)(f"{sdir.name}: {exc}; no calibration was written") from exc
        except Exception as exc:
            raise InputError(f"{sdir}: calibration failed ({type(exc).__name__}: {exc}); "
                             "no calibration was written") from exc
        results.append((sdir, cal, pathlib.Path(args.out) if args.out else sdir / "calibration.json"))
    pair = getattr(args, "pair_heading", None)
    if pair is None:
        from allsky_core.campaign.ingest import ingest_estimate_defaults  # noqa: PLC0415

        pair = bool(ingest_estimate_defaults(root).get("pair_heading", False))
    if pair and method == "auto" and len(results) >= 2:
        results = _pair_results(root, results)
    _write_all(results)
    for sdir, cal, out in results:
        print(_summary(sdir.name, cal))
        print(f"  written to {out}")
    return 0


def _pair_results(root: pathlib.Path, results: list) -> list:
    """The stations' sun headings joined with their relative heading from the same clouds, once
    (:func:`allsky_core.pipeline.estimate.pair_calibrations`); a fit that fails or is not used
    leaves the sun headings, and says why."""
    from allsky_core.pipeline.estimate import pair_calibrations  # noqa: PLC0415
    from allsky_core.pipeline.observation import load_observation  # noqa: PLC0415

    obs = load_observation(root)
    by_name = {_station_name(sdir): i for i, (sdir, _, _) in enumerate(results)}
    cals, recs = pair_calibrations(obs, {n: results[i][1] for n, i in by_name.items()})
    for r in recs:
        if r["status"] != "ok" or str(r["method"]).endswith("_unused"):
            print(f"pair heading {r['station']}: {r['method']} {r['status']}: {r.get('reason') or ''}")
    out = list(results)
    for n, i in by_name.items():
        sdir, cal, path = results[i]
        if cals[n] is not cal:
            print(f"{n}: heading joined with the pair's relative heading: "
                  f"{cals[n].diagnostics.get('heading_source')}")
            out[i] = (sdir, cals[n], path)
    return out


def _station_name(sdir: pathlib.Path) -> str:
    from allsky_core.validation import read_observation_document  # noqa: PLC0415

    return str(read_observation_document(sdir / "observation.json").get("station", sdir.name))


def _write_all(results) -> None:
    """Write every station's calibration.json, all or none (temporaries first, then the renames)."""
    import contextlib  # noqa: PLC0415
    import json  # noqa: PLC0415
    import os  # noqa: PLC0415
    import tempfile  # noqa: PLC0415

    from allsky_core.io import clean_leftovers, output_lock  # noqa: PLC0415

    with contextlib.ExitStack() as stack:
        for _, _, out in results:
            if not out.parent.is_dir():
                raise InputError(f"--out: {out}: directory {out.parent} does not exist")
            if out.exists() and not out.is_file():
                raise InputError(f"--out: {out} exists and is not a file")
            stack.enter_context(output_lock(out))
            clean_leftovers(out)
        staged = []
        try:
            for _, cal, out in results:
                fd, name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
                tmp = pathlib.Path(name)
                staged.append((tmp, out))
                with os.fdopen(fd, "w", encoding="utf-8") as fh:
                    json.dump(cal.to_dict(), fh, indent=1)  # the layout of Calibration.to_json
                    fh.flush()
                    os.fsync(fh.fileno())
            for tmp, out in staged:
                os.replace(tmp, out)
        finally:
            for tmp, _ in staged:
                with contextlib.suppress(FileNotFoundError):
                    tmp.unlink()
