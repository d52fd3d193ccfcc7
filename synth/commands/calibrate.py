"""``allsky calibrate DIR [--out JSON]``: calibrate a camera from a grid or sun-track render directory.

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

import numpy as np

from allsky_core.errors import InputError, NoDetectionError, TooFewPointsError


#: Smallest angle the sun must move over the frames for a sun-track calibration [deg].
SUN_TRACK_MIN_SPREAD_DEG = 10.0


def _stations(root: pathlib.Path):
    if (root / "observation.json").is_file():
        return [root]
    found = sorted(p.parent for p in root.glob("*/observation.json"))
    if not found:
        raise InputError(f"{root}: no observation.json here or in its station folders")
    return found


def calibrate_station(station_dir: pathlib.Path):
    """Calibrate one station folder; returns a :class:`~allsky_core.calibration.Calibration`."""
    from allsky_core.calibration import GridLayout, auto_calibrate, calibrate_grid, calibrate_sun_track
    from allsky_core.io import read_image

    from allsky_core.validation import read_observation_document  # noqa: PLC0415

    obs = read_observation_document(station_dir / "observation.json")
    spec, pos, frames = obs["lens"], obs["position"], obs["frames"]
    if not frames:
        raise InputError(f"{station_dir / 'observation.json'}: 'frames' is empty")
    images = [read_image(station_dir / f["image"]) for f in frames]
    h, w = images[0].shape[:2]
    if any(im.shape != images[0].shape for im in images):
        raise InputError(f"{station_dir / 'observation.json'}: frames have different image sizes")
    if spec.get("width", w) != w or spec.get("height", h) != h:
        raise InputError(f"{station_dir / 'observation.json'}: lens.width/height: {spec.get('width')}x"
                         f"{spec.get('height')}: expected the size of the images, {w}x{h}")
    spec = {**spec, "width": w, "height": h}
    utc = [f["utc"] for f in frames]
    lat, lon, alt = pos["latitude_deg"], pos["longitude_deg"], pos["altitude_m"]
    if len(images) > 1:
        # A sun track needs the sun to move across the sky; frames minutes apart (the study renders)
        # only add sun observations to the zero-click calibration.
        from allsky_core.calibration import sun_direction_enu

        d = sun_direction_enu(utc, lat, lon, alt)
        spread = math.degrees(math.acos(float(np.clip(np.min(d @ d[0]), -1.0, 1.0))))
        if spread >= SUN_TRACK_MIN_SPREAD_DEG:
            return calibrate_sun_track(images, utc, spec, lat, lon, alt)
        return auto_calibrate(images[0], spec, utc[0], lat, lon, alt, extra_frames=list(zip(images[1:], utc[1:])))
    layout = GridLayout.from_dict(obs["calibration_grid"]) if isinstance(obs.get("calibration_grid"), dict) \
        else GridLayout()
    try:
        return calibrate_grid(images[0], spec, layout)
    except (NoDetectionError, TooFewPointsError) as grid_error:
        try:
            return auto_calibrate(images[0], spec, utc[0], lat, lon, alt)
        except NoDetectionError as exc:
            raise NoDetectionError(f"{station_dir}: neither a grid ({grid_error}) nor a sky ({exc})") from exc


def _summary(name, cal) -> str:
    cam = cal.camera
    se = cal.standard_errors
    lines = [f"{name}: {cal.method}, projection {cam.lens.projection}, reprojection RMSE {cal.rmse_px:.3f} px"]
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
    from allsky_core.io import read_image  # noqa: PLC0415
    from allsky_core.validation import read_observation_document  # noqa: PLC0415

    for sdir in stations:  # every file checked before the first (slow) calibration
        obs = read_observation_document(sdir / "observation.json")
        for f in obs["frames"]:
            h, w = read_image(sdir / f["image"]).shape[:2]
            lens = obs["lens"]
            if lens.get("width", w) != w or lens.get("height", h) != h:
                raise InputError(f"{sdir / 'observation.json'}: lens.width/height: {lens.get('width')}x"
                                 f"{lens.get('height')}: expected the size of the images, {w}x{h} ({f['image']})")
    results = []
    for sdir in stations:
        try:
            cal = calibrate_station(sdir)
        except InputError as exc:
            raise type(exc)(f"{sdir.name}: {exc}; no calibration was written") from exc
        except Exception as exc:
            raise InputError(f"{sdir}: calibration failed ({type(exc).__name__}: {exc}); "
                             "no calibration was written") from exc
        results.append((sdir, cal, pathlib.Path(args.out) if args.out else sdir / "calibration.json"))
    _write_all(results)
    for sdir, cal, out in results:
        print(_summary(sdir.name, cal))
        print(f"  written to {out}")
    return 0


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
