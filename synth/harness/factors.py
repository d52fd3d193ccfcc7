"""Study factors: how each swept value edits a scene dict or the estimate options.

A factor is applied to a copy of the base scene's dict (the structure of the
scene TOML, ``synth/scene.py``); the renderer validates the result. Estimate
factors (``method``, ``segmentation``, ``partner_heading``) change :class:`EstimateOptions` instead.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Callable

from allsky_core.errors import InputError


class StudyError(InputError):
    """A study file or a study run is not usable (unknown factor, empty range, dead scheduler...)."""


def _stations(scene: dict) -> list:
    st = scene.get("stations") or []
    if not st:
        raise StudyError("scene has no stations to apply a camera factor to")
    return st


def _cam(station: dict) -> dict:
    return station.setdefault("camera", {})


def _sensor(station: dict) -> dict:
    return station.setdefault("sensor", {})


def _set_projection(scene, v):
    for s in _stations(scene):
        _cam(s)["projection"] = str(v)
        if v != "polynomial":
            _cam(s).pop("k", None)


def _set_fov(scene, v):
    for s in _stations(scene):
        _cam(s)["fov_deg"] = float(v)


def _site_alt(scene) -> float:
    return float((scene.get("site") or {}).get("altitude_m", 0.0))


def _set_cloud_base(scene, v):
    """Cloud base ``v`` metres above the site: cumulus keep their thickness; fields get a fixed base."""
    base = _site_alt(scene) + float(v)
    clouds = scene.get("clouds") or []
    if not clouds:
        raise StudyError("cloud_base_m: the base scene has no clouds to move")
    for c in clouds:
        if c.get("type", "cumulus") == "cumulus":
            thick = float(c["top_altitude_m"]) - float(c["base_altitude_m"])
            c["base_altitude_m"] = base
            c["top_altitude_m"] = base + thick
        else:
            c["base_altitude_m"] = [base, base]


def _station_enu(scene, station) -> list:
    if station.get("enu_m") is not None:
        return [float(x) for x in station["enu_m"]]
    import pymap3d  # noqa: PLC0415

    site = scene["site"]
    e, n, u = pymap3d.geodetic2enu(station["latitude_deg"], station["longitude_deg"], station["altitude_m"],
                                   site["latitude_deg"], site["longitude_deg"], site.get("altitude_m", 0.0))
    return [float(e), float(n), float(u)]


def _set_baseline(scene, v):
    """Move every station after the first along its bearing from the first so that A-B is ``v`` metres."""
    st = _stations(scene)
    if len(st) < 2:
        raise StudyError("baseline_m: the base scene needs at least two stations")
    a = _station_enu(scene, st[0])
    b0 = _station_enu(scene, st[1])
    de, dn = b0[0] - a[0], b0[1] - a[1]
    d = math.hypot(de, dn)
    scale = float(v) / d if d > 0 else None
    for i, s in enumerate(st[1:], start=1):
        p = _station_enu(scene, s)
        if scale is None:
            p = [a[0] + float(v) * i, a[1], p[2]]
        else:
            p = [a[0] + (p[0] - a[0]) * scale, a[1] + (p[1] - a[1]) * scale, p[2]]
        for k in ("latitude_deg", "longitude_deg", "altitude_m"):
            s.pop(k, None)
        s["enu_m"] = p
    if st[0].get("enu_m") is None:
        for k in ("latitude_deg", "longitude_deg", "altitude_m"):
            st[0].pop(k, None)
        st[0]["enu_m"] = a


def _set_heading(scene, v):
    """True heading (mounting error against the nominal north-up) of every station [deg]."""
    for s in _stations(scene):
        _cam(s)["heading_deg"] = float(v)


def _set_tilt(scene, v):
    """True tilt (levelling error) of every station [deg], towards ``tilt_azimuth_deg`` (default 45)."""
    for s in _stations(scene):
        _cam(s)["tilt_deg"] = float(v)
        _cam(s).setdefault("tilt_azimuth_deg", 45.0)


def _set_tilt_azimuth(scene, v):
    for s in _stations(scene):
        _cam(s)["tilt_azimuth_deg"] = float(v)


def _set_tilt_stations(scene, v):
    """Which stations keep the tilt: ``"all"`` or station names joined by ``+`` (``"B"``, ``"A+C"``); the others
    are levelled (applied after ``tilt_deg``). Independent levelling errors tilt the stations differently, which a
    stereo base feels at first order; a tilt common to all stations mostly moves the clouds sideways."""
    if str(v) == "all":
        return
    names = [n for n in str(v).split("+") if n]
    st = _stations(scene)
    known = [s.get("name") for s in st]
    bad = [n for n in names if n not in known]
    if not names or bad:
        raise StudyError(f"tilt_stations: unknown station(s) {bad or [v]}; expected 'all' or names of {known} "
                         "joined by '+'")
    for s in st:
        if s.get("name") not in names:
            _cam(s)["tilt_deg"] = 0.0


def _set_noise(scene, v):
    """Sensor noise level: 0 turns noise off; otherwise it scales the relative shot and read noise."""
    x = float(v)
    if x < 0:
        raise StudyError(f"noise: expected a noise scale >= 0, got {v!r}")
    for s in _stations(scene):
        sen = _sensor(s)
        if x == 0:
            sen["noise"] = False
        else:
            sen["noise"] = True
            sen["full_well_e"] = 20000.0 / (x * x)
            sen["read_noise_e"] = 5.0
    return None


def _set_size(scene, v):
    scene.setdefault("render", {})["size"] = int(v)


def _set_spp(scene, v):
    scene.setdefault("render", {})["spp"] = int(v)


def _set_seed(scene, v):
    """Cloud-field seed: every cloud (offset by its index), the render and the sensor noise."""
    k = int(v)
    for i, c in enumerate(scene.get("clouds") or []):
        c["seed"] = k * 1000 + i
    scene.setdefault("render", {})["seed"] = k
    for s in scene.get("stations") or []:
        _sensor(s)["noise_seed"] = k


def _set_representation(scene, v):
    scene.setdefault("render", {})["representation"] = str(v)


def _set_cloud_texture(scene, v):
    scene.setdefault("render", {})["cloud_texture"] = float(v)


def _set_base_rounding(scene, v):
    for c in scene.get("clouds", []):
        c["base_rounding"] = float(v)


#: Ranges of the ``random_layout`` factor (see :func:`random_layout`).
RANDOM_LAYOUT = {
    "n_clouds": (5, 8),                 # cumulus per scene [-]
    "base_m": (400.0, 3000.0),          # cloud base above the site [m]
    "thickness_m": (400.0, 1000.0),     # top minus base [m]
    "width_m": (300.0, 1000.0),         # footprint diameter [m]
    "zenith_max_deg": 62.0,             # clouds placed within this zenith angle of the stations' midpoint [deg]
    "touching": 0.35,                   # share of clouds placed against a previous one [-]
    "baseline_m": (100.0, 1000.0),      # distance between the two stations [m]
    "lenses": (("equidistant", 190.0), ("equisolid", 185.0), ("stereographic", 190.0), ("equisolid", 180.0),
               ("equidistant", 185.0)),
    "tilt_max_deg": 3.0,                # true tilt, uniform [deg]
    "nominal_heading_sigma_deg": 3.0,   # what the field team knows of the heading, 1 sigma [deg]
    # ... and of the levelling, per component: the RMS of a component of the drawn tilts (magnitude
    # uniform in 0-tilt_max_deg towards a random azimuth: sqrt(tilt_max^2 / 6) = 1.22 deg) [deg]. It
    # was 2 deg, wider than the tilts it stood for, which made every tilt-driven interval over-cover
    # (seeds 1201-1340: 98 of 98 sun headings within their 95 % intervals).
    "nominal_tilt_sigma_deg": math.sqrt(3.0 ** 2 / 6.0),
    "sun_hidden": 0.4,                  # share of scenes with the sun behind a cloud at station B [-]
}


def random_layout(scene, v):
    """Replace the scene's stations and clouds by a random layout drawn from seed ``v``.

    Two stations ``RANDOM_LAYOUT["baseline_m"]`` apart on a random bearing, each with a lens
    drawn from ``lenses``, a true heading uniform in 0-360 deg and a tilt uniform up to
    ``tilt_max_deg`` towards a random azimuth; the nominal mount is what a field team with a
    compass and a spirit level would know: the true heading plus a normal error of
    ``nominal_heading_sigma_deg`` (that sigma), level with ``nominal_tilt_sigma_deg``. Clouds:
    volume-or-surface cumulus (the scene's representation) with bases, thicknesses and widths
    uniform in their ranges, centred uniformly in the disc the stations see within
    ``zenith_max_deg`` at that base; a ``touching`` share is put against an earlier cloud
    (edge to edge, its own base), near or far. With probability ``sun_hidden`` one more
    cloud sits on station B's line of sight to the sun. One frame at the scene's first time.
    """
    import numpy as np  # noqa: PLC0415

    R = RANDOM_LAYOUT
    rng = np.random.default_rng(int(v) + 7_000_003)
    site = scene.get("site") or {}
    t = scene.get("time") or {}
    utc = t.get("utc") or (t.get("times") or ["2026-06-21T10:30:00Z"])[0]
    scene["time"] = {"utc": utc}
    base_b = float(rng.uniform(*R["baseline_m"]))
    bearing = float(rng.uniform(0.0, 2 * math.pi))
    pos = [[0.0, 0.0, 2.0], [base_b * math.sin(bearing), base_b * math.cos(bearing), 2.0]]
    size = int((scene.get("render") or {}).get("size") or 160)
    stations = []
    for i, name in enumerate(("A", "B")):
        proj, fov = R["lenses"][int(rng.integers(len(R["lenses"])))]
        heading = float(rng.uniform(0.0, 360.0))
        tilt = float(rng.uniform(0.0, R["tilt_max_deg"]))
        tilt_az = float(rng.uniform(0.0, 360.0))
        nominal = (heading + float(rng.normal(0.0, R["nominal_heading_sigma_deg"]))) % 360.0
        stations.append({
            "name": name, "enu_m": pos[i],
            "camera": {"projection": proj, "fov_deg": fov, "size": size, "heading_deg": heading,
                       "tilt_deg": tilt, "tilt_azimuth_deg": tilt_az},
            "sensor": {"noise_seed": int(v) * 10 + i},
            "nominal_mount": {"heading_deg": nominal, "heading_sigma_deg": R["nominal_heading_sigma_deg"],
                              "tilt_deg": 0.0, "tilt_sigma_deg": R["nominal_tilt_sigma_deg"]},
        })
    mid = np.array([(pos[0][0] + pos[1][0]) / 2, (pos[0][1] + pos[1][1]) / 2])
    clouds = []
    n = int(rng.integers(R["n_clouds"][0], R["n_clouds"][1] + 1))
    for k in range(n):
        base = float(rng.uniform(*R["base_m"]))
        thick = float(rng.uniform(*R["thickness_m"]))
        width = float(rng.uniform(*R["width_m"]))
        if clouds and rng.uniform() < R["touching"]:
            other = clouds[int(rng.integers(len(clouds)))]
            ang = float(rng.uniform(0.0, 2 * math.pi))
            d = 0.5 * (width + other["width_m"]) * 0.9
            c = np.asarray(other["centre_enu_m"]) + d * np.array([math.sin(ang), math.cos(ang)])
        else:
            r = base * math.tan(math.radians(R["zenith_max_deg"])) * math.sqrt(float(rng.uniform()))
            ang = float(rng.uniform(0.0, 2 * math.pi))
            c = mid + r * np.array([math.sin(ang), math.cos(ang)])
        clouds.append({"type": "cumulus", "centre_enu_m": [float(c[0]), float(c[1])], "base_altitude_m":
                       float(site.get("altitude_m", 0.0)) + base, "top_altitude_m":
                       float(site.get("altitude_m", 0.0)) + base + thick, "width_m": width,
                       "seed": int(v) * 100 + k})
    if rng.uniform() < R["sun_hidden"]:
        from allsky_core.calibration.sun import sun_zenith_azimuth  # noqa: PLC0415

        zen, az = sun_zenith_azimuth(utc, float(site.get("latitude_deg", 0.0)), float(site.get("longitude_deg", 0.0)))
        base = float(rng.uniform(800.0, 2000.0))
        d = base * math.tan(math.radians(zen))
        c = np.asarray(pos[1][:2]) + d * np.array([math.sin(math.radians(az)), math.cos(math.radians(az))])
        clouds.append({"type": "cumulus", "centre_enu_m": [float(c[0]), float(c[1])],
                       "base_altitude_m": float(site.get("altitude_m", 0.0)) + base,
                       "top_altitude_m": float(site.get("altitude_m", 0.0)) + base + 600.0,
                       "width_m": 700.0, "seed": int(v) * 100 + 99})
    scene["stations"] = stations
    scene["clouds"] = clouds
    scene.pop("wind", None)


@dataclasses.dataclass(frozen=True)
class Factor:
    """One sweepable factor.

    Parameters
    ----------
    name : str
        Name used in ``[factors]`` and as a column of the results table.
    target : str
        ``"scene"`` (edits the scene dict) or ``"estimate"`` (an estimate option).
    apply : callable or None
        ``apply(scene_dict, value)`` for scene factors.
    help : str
        What the value means, with its unit.
    """

    name: str
    target: str
    apply: Callable | None
    help: str


FACTORS = {f.name: f for f in (
    Factor("projection", "scene", _set_projection, "true lens projection of every station"),
    Factor("fov_deg", "scene", _set_fov, "true field of view of every station [deg]"),
    Factor("cloud_base_m", "scene", _set_cloud_base, "cloud base height above the site [m]"),
    Factor("baseline_m", "scene", _set_baseline, "distance between the first two stations [m]"),
    Factor("heading_deg", "scene", _set_heading, "true heading (mounting error vs north-up) [deg]"),
    Factor("tilt_deg", "scene", _set_tilt, "true tilt (levelling error) [deg]"),
    Factor("tilt_azimuth_deg", "scene", _set_tilt_azimuth, "azimuth the tilt leans towards [deg]"),
    Factor("tilt_stations", "scene", _set_tilt_stations, "stations the tilt applies to: 'all' or names joined by '+'"),
    Factor("noise", "scene", _set_noise, "sensor noise scale (0 = off, 1 = nominal) [-]"),
    Factor("size", "scene", _set_size, "image size (resolution) [px]"),
    Factor("spp", "scene", _set_spp, "samples per pixel [-]"),
    Factor("seed", "scene", _set_seed, "cloud field, render and noise seed [-]"),
    Factor("representation", "scene", _set_representation, "cloud representation: surface or volume"),
    Factor("cloud_texture", "scene", _set_cloud_texture,
           "contrast of the pattern on surface clouds' skin (0 = uniform; render.cloud_texture) [-]"),
    Factor("base_rounding", "scene", _set_base_rounding,
           "rounding of every cloud's lower edge: 1 undercut, 0.5 the generator's default, 0 sides at right "
           "angles to the flat base (clouds.base_rounding) [-]"),
    Factor("random_layout", "scene", random_layout,
           "random two-station layout and cloud field drawn from this seed (RANDOM_LAYOUT ranges) [-]"),
    Factor("method", "estimate", None, "estimator preset: 'auto' (our calibration) or 'thesis'"),
    Factor("segmentation", "estimate", None,
           "cloud segmentation method (clear_sky_colour, clear_sky_fit, hyta, rbr, hsv_thesis)"),
    Factor("partner_heading", "estimate", None,
           "a station without the sun takes its heading from a partner's view (true) or keeps the compass (false)"),
    Factor("pair_heading", "estimate", None,
           "two stations with sun headings join them with their relative heading from the same clouds (true/false)"),
)}


def _number(v, lo=None, hi=None, lo_open=False, integer=False):
    """Why ``v`` is not an acceptable number (None when it is)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return "expected an integer" if integer else "expected a number"
    if integer and not isinstance(v, int):
        return "expected an integer"
    if not math.isfinite(v):
        return "expected a finite number"
    if lo is not None and (v <= lo if lo_open else v < lo):
        return f"expected a value {'above' if lo_open else 'of at least'} {lo:g}"
    if hi is not None and v > hi:
        return f"expected a value of at most {hi:g}"
    return None


def _one_of(*choices):
    def check(v):
        return None if isinstance(v, str) and v in choices else f"expected one of {', '.join(map(repr, choices))}"
    return check


def _text(v):
    return None if isinstance(v, str) and v else "expected a non-empty string"


#: What each scene factor's values must be (ranges the scene schema checks again on every case).
_VALUE_CHECKS = {
    "projection": _one_of("equidistant", "equisolid", "orthographic", "stereographic", "rectilinear", "polynomial"),
    "fov_deg": lambda v: _number(v, 0.0, 360.0, lo_open=True),
    "cloud_base_m": lambda v: _number(v, 0.0, 20000.0, lo_open=True),
    "baseline_m": lambda v: _number(v, 0.0, 1e6, lo_open=True),
    "heading_deg": lambda v: _number(v, -360.0, 360.0),
    "tilt_deg": lambda v: _number(v, 0.0, 90.0),
    "tilt_azimuth_deg": lambda v: _number(v, -360.0, 360.0),
    "tilt_stations": _text,
    "noise": lambda v: _number(v, 0.0, 1e3),
    "size": lambda v: _number(v, 16, 16384, integer=True),
    "spp": lambda v: _number(v, 1, 65536, integer=True),
    "seed": lambda v: _number(v, 0, 2**31 - 1, integer=True),
    "representation": _one_of("surface", "volume"),
    "cloud_texture": lambda v: _number(v, 0.0, 0.9),
    "base_rounding": lambda v: _number(v, 0.0, 1.0),
}


def check_factor_values(name: str, values: list, where: str) -> None:
    """Refuse a value of a scene factor that is of the wrong type or out of range, naming it."""
    check = _VALUE_CHECKS.get(name)
    if check is None:
        return
    for i, v in enumerate(values):
        why = check(v)
        if why is not None:
            raise StudyError(f"{where}.{name}[{i}]: {v!r}: {why} ({FACTORS[name].help})")


def set_dotted(d: dict, dotted: str, value) -> None:
    """Set ``d[a][b]...`` from ``"a.b..."``; list indices are integers (``stations.0.camera.fov_deg``)."""
    parts = dotted.split(".")
    if not dotted or any(not p for p in parts):
        raise StudyError(f"fixed override {dotted!r}: expected a dotted path such as 'stations.0.camera.fov_deg'")
    cur = d
    for i, p in enumerate(parts[:-1]):
        nxt_is_index = parts[i + 1].isdigit()
        if not isinstance(cur, (dict, list)):
            raise StudyError(f"fixed override {dotted!r}: {'.'.join(parts[:i]) or '<scene>'!r} is a value "
                             f"({cur!r}), not a table or a list")
        if isinstance(cur, list):
            if not p.lstrip("-").isdigit():
                raise StudyError(f"fixed override {dotted!r}: {p!r} must be a list index (an integer)")
            idx = int(p)
            if not -len(cur) <= idx < len(cur):
                raise StudyError(f"fixed override {dotted!r}: index {idx} out of range")
            cur = cur[idx]
        else:
            if p not in cur or cur[p] is None:
                cur[p] = [] if nxt_is_index else {}
            cur = cur[p]
    last = parts[-1]
    if isinstance(cur, list):
        if not last.lstrip("-").isdigit() or not -len(cur) <= int(last) < len(cur):
            raise StudyError(f"fixed override {dotted!r}: {last!r} is not an index of a list of {len(cur)}")
        cur[int(last)] = value
    elif isinstance(cur, dict):
        cur[last] = copy.deepcopy(value)
    else:
        raise StudyError(f"fixed override {dotted!r}: {'.'.join(parts[:-1])!r} is a value ({cur!r}), "
                         "not a table")


def apply_scene_factors(scene: dict, values: dict) -> dict:
    """A copy of ``scene`` with every scene factor of ``values`` applied (in FACTORS order)."""
    out = copy.deepcopy(scene)
    for name in FACTORS:
        if name in values and FACTORS[name].target == "scene":
            FACTORS[name].apply(out, values[name])
    return out
