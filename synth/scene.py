"""Scene files: TOML descriptions of a site, its sky, stations and clouds.

A scene is validated on load by pydantic v2 models (unknown keys rejected); a
bad scene raises :class:`SceneError` naming the field path and what was
expected. Frames follow ``docs/conventions.md``: positions are in the ENU frame
of the scene's ``site`` (x east, y north, z up, metres), altitudes above mean
sea level, azimuths clockwise from north, wind directions meteorological
("from").

Use :func:`load_scene` with a path, the name of a built-in scene
(``scenes/<name>.toml``) or a dict of the same structure.

Schema (TOML tables; every key optional unless marked *required*)
-----------------------------------------------------------------
``name`` *required*, ``description``
``[site]`` latitude_deg*, longitude_deg*, altitude_m (metres above sea level; ENU origin)
``[time]`` ``utc = "2026-06-21T10:30:00Z"`` or ``times = [...]`` (a sequence), and
    optionally ``sun = {zenith_deg, azimuth_deg}`` instead of the ephemeris (pvlib SPA)
``[sky]`` turbidity, albedo, sun_scale, sky_scale, sun_aperture_deg (Mitsuba ``sunsky``); haze_optical_depth,
    haze_angstrom, haze_g, haze_albedo, haze_diffuse_fraction, haze_scale_height_m, haze_variation,
    haze_variation_scale_m, haze_variation_seed (a boundary-layer haze, :class:`Sky`)
``[ground]`` albedo, size_m, enabled (a plane at the site altitude, ENU z = 0)
``[[stations]]`` name*, ``enu_m = [e, n, u]`` or latitude_deg/longitude_deg/altitude_m;
    ``[stations.camera]`` projection, fov_deg, size or width/height, radius_px or fill,
    k (polynomial), principal_offset_px, heading_deg, tilt_deg, tilt_azimuth_deg;
    ``[stations.sensor]`` :class:`synth.response.ResponseSettings` (exposure_ev or
    auto_exposure_percentile, full_well_e, read_noise_e, gain_e_per_dn, noise, noise_seed,
    bloom, vignetting, format png/jpeg, jpeg_quality, ...)
``[[clouds]]`` ``type = "cumulus"``: centre_enu_m = [e, n] or latitude_deg/longitude_deg,
    base_altitude_m*, top_altitude_m*, width_m*, seed, base_rounding (0-1, default 0.5), representation;
    ``type = "field"``: count or cloud_fraction, base_altitude_m = [lo, hi],
    thickness_m = [lo, hi] (default [500, 1500]) or top_altitude_m = [lo, hi], width_m = [lo, hi], extent_m,
    inner_extent_m (a square left clear in the middle: a far field about a near one), centre_enu_m, gap_m, seed,
    base_rounding, representation;
    ``type = "les"``: path*, lwc_variable or ql_variable, reff_variable, density_variable or density_kg_m3,
    time_index, threshold_g_m3, min_cells, centre_enu_m, surface_altitude_m or base_altitude_m (:class:`LesClouds`)
``[wind]`` speed_mps*, direction_deg* (meteorological: where it blows from)
``[render]`` size, spp, seed, max_depth, representation ("surface" | "volume"),
    cloud_reflectance, cloud_extinction_per_m, cloud_albedo, cloud_g, similarity_g,
    volume_resolution, cloud_texture (surface clouds), cloud_optics ("bulk" | "microphysical"),
    ``[render.microphysics]`` :class:`MicrophysicsSpec` (droplet_number_per_cm3, adiabatic_fraction,
    lwc_lapse_g_m3_per_km, dispersion_k, turbulence, phase "mie" | "double_hg", similarity_g,
    peak_truncation_deg, table_size), denoise (OIDN on the radiance, synth.denoise)
``[[obstacles]]`` type (box | mast | tree), station, centre_enu_m*, bottom_up_m, top_up_m*, width_m*,
    depth_m, heading_deg, albedo (buildings, masts and trees around a station; :class:`Obstacle`)
``[calibration_grid]`` station, height_m, spacing_m, count, marker_radius_m, marker_standoff_m,
    radiance, plate_albedo, plate_margin_m (thesis section 3.1.2.2), or points_enu_m = [[e, n, u], ...]
    (markers anywhere, facing the station)
"""

from __future__ import annotations

import copy
import datetime as _dt
import math
import pathlib
import tomllib
from typing import Annotated, Any, Literal, Optional, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from allsky_core.camera import Camera, Mount, enu_from_zenith_azimuth
from allsky_core.errors import InputError
from allsky_core.lens import FISHEYE_FOV_RANGE_DEG, PROJECTIONS, Lens
from allsky_core.validation import NAME_PATTERN
from synth.clouds import DEFAULT_BASE_ROUNDING
from synth.response import ResponseSettings
from synth.sun import solar_position

#: Directory of the built-in scenes.
SCENES_DIR = pathlib.Path(__file__).resolve().parent.parent / "scenes"


class SceneError(InputError):
    """A scene file or dict is unreadable or does not validate."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


# -- site, time, sky, ground ----------------------------------------------------------


class Site(_Model):
    """Reference point of the scene's ENU frame."""

    latitude_deg: float = Field(ge=-90.0, le=90.0)
    longitude_deg: float = Field(ge=-180.0, le=180.0)
    altitude_m: float = Field(0.0, ge=-500.0, le=9000.0)


class SunSpec(_Model):
    """A sun direction given directly instead of from the ephemeris."""

    zenith_deg: float = Field(ge=0.0, le=180.0)
    azimuth_deg: float = Field(ge=-360.0, le=360.0)


def _parse_utc(value: str) -> _dt.datetime:
    if not isinstance(value, str):
        raise ValueError(f"expected an ISO 8601 UTC string such as '2026-06-21T10:30:00Z', got {value!r}")
    try:
        t = _dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError:
        raise ValueError(f"expected an ISO 8601 UTC string such as '2026-06-21T10:30:00Z', got {value!r}") from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=_dt.timezone.utc)
    return t.astimezone(_dt.timezone.utc)


def format_utc(t: _dt.datetime) -> str:
    """ISO 8601 with a ``Z`` suffix (``docs/conventions.md``)."""
    t = t.astimezone(_dt.timezone.utc)
    s = t.strftime("%Y-%m-%dT%H:%M:%S")
    if t.microsecond:
        s += f".{t.microsecond:06d}".rstrip("0")
    return s + "Z"


class TimeSpec(_Model):
    """When the scene is seen: one ``utc`` or a sequence ``times``.

    The sun comes from pvlib's SPA unless ``sun`` gives it directly (then it is
    the same for every frame).
    """

    utc: Optional[str] = None
    times: Optional[list[str]] = None
    sun: Optional[SunSpec] = None

    @field_validator("utc")
    @classmethod
    def _check_utc(cls, v):
        if v is not None:
            _parse_utc(v)
        return v

    @field_validator("times")
    @classmethod
    def _check_times(cls, v):
        if v is not None:
            if len(v) == 0:
                raise ValueError("expected at least one time")
            ts = [_parse_utc(x) for x in v]
            if any(b <= a for a, b in zip(ts, ts[1:])):
                raise ValueError("expected strictly increasing times")
        return v

    @model_validator(mode="after")
    def _one_of(self):
        if (self.utc is None) == (self.times is None):
            raise ValueError("give exactly one of 'utc' (one frame) or 'times' (a sequence)")
        return self

    @property
    def frames_utc(self) -> list[_dt.datetime]:
        """The frame times (UTC datetimes)."""
        return [_parse_utc(x) for x in (self.times if self.times is not None else [self.utc])]


class Sky(_Model):
    """Mitsuba's Hosek-Wilkie ``sunsky`` emitter, and an optional boundary-layer aerosol haze.

    ``turbidity`` sets the whole atmosphere's aerosol in the Hosek-Wilkie model (clear-sky colour
    and, with it, the aureole). ``haze_optical_depth`` > 0 adds a layer of aerosol near the ground
    (scale height ``haze_scale_height_m``) in front of everything the camera sees: it dims what
    lies behind it by its slant optical depth and adds the sunlight it scatters once, with a
    Henyey-Greenstein phase of asymmetry ``haze_g`` (the bright, whitish circumsolar region of a
    hazy tropical sky), a share ``haze_diffuse_fraction`` of it spread evenly, albedo ``haze_albedo`` and Angstrom exponent ``haze_angstrom``
    (:func:`synth.render.apply_haze`); ``haze_variation`` > 0 lets its optical depth vary across
    the site (:func:`synth.render.haze_variation_factor`).
    """

    turbidity: float = Field(3.0, ge=1.0, le=10.0)
    albedo: float = Field(0.15, ge=0.0, le=1.0)
    sun_scale: float = Field(1.0, ge=0.0)
    sky_scale: float = Field(1.0, ge=0.0)
    sun_aperture_deg: float = Field(0.5358, gt=0.0, le=10.0)
    #: vertical optical depth of the haze layer at 550 nm (0: none) [-]
    haze_optical_depth: float = Field(0.0, ge=0.0, le=5.0)
    #: Angstrom exponent: optical depth ~ wavelength^-alpha [-]
    haze_angstrom: float = Field(1.0, ge=-1.0, le=4.0)
    #: Henyey-Greenstein asymmetry of the haze's phase function [-]
    haze_g: float = Field(0.7, ge=0.0, lt=1.0)
    #: single-scattering albedo of the haze [-]
    haze_albedo: float = Field(0.9, ge=0.0, le=1.0)
    #: share of the haze's scattered light spread evenly over all directions instead of the
    #: HG lobe: a stand-in for light scattered more than once (the grey band at the horizon) [-]
    haze_diffuse_fraction: float = Field(0.0, ge=0.0, le=1.0)
    #: e-folding height of the haze's extinction above the ground [m]
    haze_scale_height_m: float = Field(1500.0, gt=0.0, le=20000.0)
    #: standard deviation of the natural log of the haze's optical depth across the site: the
    #: aerosol varies horizontally (a lognormal factor of mean 1 on ``haze_optical_depth``, fixed
    #: in the site's ENU frame, so every station sees the same haze) [-]
    haze_variation: float = Field(0.0, ge=0.0, le=1.0)
    #: horizontal correlation length of that variation (Gaussian covariance) [m]
    haze_variation_scale_m: float = Field(5000.0, gt=0.0)
    #: seed of the variation's random field [-]
    haze_variation_seed: int = Field(0, ge=0)


class Ground(_Model):
    """A large diffuse ground plane at the site altitude (ENU z = 0)."""

    albedo: float = Field(0.15, ge=0.0, le=1.0)
    size_m: float = Field(200_000.0, gt=0.0)
    enabled: bool = True


# -- stations ------------------------------------------------------------------------------


class CameraSpec(_Model):
    """The true camera of a station: lens and mount.

    ``size`` (square) or ``width``/``height`` [px]; image circle from
    ``radius_px`` or ``fill`` (fraction of half the shorter side, default 1);
    principal point at the image centre plus ``principal_offset_px``.
    """

    projection: str = "equidistant"
    fov_deg: float = 190.0
    size: Optional[int] = Field(None, gt=0, le=16384)
    width: Optional[int] = Field(None, gt=0, le=16384)
    height: Optional[int] = Field(None, gt=0, le=16384)
    radius_px: Optional[float] = Field(None, gt=0.0)
    fill: Optional[float] = Field(None, gt=0.0, le=5.0)
    k: list[float] = Field(default_factory=list, max_length=4)
    principal_offset_px: tuple[float, float] = (0.0, 0.0)
    heading_deg: float = 0.0
    tilt_deg: float = Field(0.0, ge=0.0, le=90.0)
    tilt_azimuth_deg: float = 0.0

    @field_validator("projection")
    @classmethod
    def _check_projection(cls, v):
        if v not in PROJECTIONS:
            raise ValueError(f"unknown projection {v!r}; expected one of {', '.join(PROJECTIONS)}")
        return v

    @model_validator(mode="after")
    def _check(self):
        if self.projection == "rectilinear":
            if not 0.0 < self.fov_deg < 160.0:
                raise ValueError(f"fov_deg: {self.fov_deg:g} out of range for rectilinear, expected 0 to 160 deg")
        else:
            lo, hi = FISHEYE_FOV_RANGE_DEG
            if not lo <= self.fov_deg <= hi:
                raise ValueError(f"fov_deg: {self.fov_deg:g} out of range, expected {lo:g} to {hi:g} deg")
            if self.projection == "orthographic" and self.fov_deg > 180.0:
                raise ValueError(f"fov_deg: {self.fov_deg:g} too wide for orthographic, expected at most 180 deg")
        if self.size is not None and (self.width is not None or self.height is not None):
            raise ValueError("give either 'size' or 'width'/'height', not both")
        if self.radius_px is not None and self.fill is not None:
            raise ValueError("give either 'radius_px' or 'fill', not both")
        if self.k and self.projection != "polynomial":
            raise ValueError(f"k: coefficients are only used by 'polynomial', not {self.projection!r}")
        return self

    def image_size(self) -> tuple[int, int]:
        """(width, height) [px]."""
        if self.size is not None:
            return self.size, self.size
        w = self.width or self.height or 512
        h = self.height or self.width or 512
        return w, h

    def with_size(self, size: int) -> "CameraSpec":
        """A copy with a square image of ``size`` px; radius and offsets scale with it."""
        w, h = self.image_size()
        s = size / min(w, h)
        upd: dict[str, Any] = {"size": int(size), "width": None, "height": None}
        if self.radius_px is not None:
            upd["radius_px"] = self.radius_px * s
        upd["principal_offset_px"] = (self.principal_offset_px[0] * s, self.principal_offset_px[1] * s)
        return self.model_copy(update=upd)

    def scaled(self, factor: float) -> "CameraSpec":
        """A copy with the image ``factor`` times the size, aspect ratio kept (width and height
        rounded to whole pixels); the image circle and offsets scale with the shorter side."""
        if not (factor > 0 and math.isfinite(factor)):
            raise SceneError(f"scale: expected a positive factor, got {factor!r}")
        w, h = self.image_size()
        nw, nh = max(1, int(round(w * factor))), max(1, int(round(h * factor)))
        s = min(nw, nh) / min(w, h)
        upd: dict[str, Any] = {"size": None, "width": nw, "height": nh}
        if self.radius_px is not None:
            upd["radius_px"] = self.radius_px * s
        upd["principal_offset_px"] = (self.principal_offset_px[0] * s, self.principal_offset_px[1] * s)
        return self.model_copy(update=upd)

    def to_camera(self) -> Camera:
        """The :class:`allsky_core.Camera` this spec describes."""
        w, h = self.image_size()
        radius = self.radius_px if self.radius_px is not None else (self.fill or 1.0) * min(w, h) / 2.0
        cx = (w - 1) / 2.0 + self.principal_offset_px[0]
        cy = (h - 1) / 2.0 + self.principal_offset_px[1]
        if self.projection == "rectilinear":
            # Lens.from_fov accepts rectilinear fov as the circle's full angle.
            lens = Lens.from_fov("rectilinear", self.fov_deg, radius, w, h, cx, cy)
        else:
            lens = Lens.from_fov(self.projection, self.fov_deg, radius, w, h, cx, cy, tuple(self.k))
        mount = Mount(self.heading_deg, self.tilt_deg, self.tilt_azimuth_deg)
        return Camera(lens, mount)


class NominalMount(_Model):
    """What the field team knows of a station's mount before calibrating (``observation.json``'s ``mount``).

    The default is the thesis's set-up: levelled and turned north-up with a digital compass
    (heading 0 +- 1 deg, tilt 0 +- 1 deg; section 3.1.1), whatever the true ``camera`` mount
    is. ``known = false`` writes no mount: the heading is unknown until the sun or a partner
    station gives it, as for the real pair (``scenes/campaigns/wahrsis.toml``).
    """

    known: bool = True
    heading_deg: float = Field(0.0, ge=-360.0, le=360.0)
    heading_sigma_deg: float = Field(1.0, gt=0.0, le=180.0)
    tilt_deg: float = Field(0.0, ge=0.0, le=90.0)
    tilt_azimuth_deg: float = Field(0.0, ge=-360.0, le=360.0)
    tilt_sigma_deg: float = Field(1.0, gt=0.0, le=90.0)

    def to_observation(self) -> dict | None:
        """The ``mount`` entry of ``observation.json`` (None when unknown) [deg]."""
        if not self.known:
            return None
        return {k: float(getattr(self, k)) for k in
                ("heading_deg", "heading_sigma_deg", "tilt_deg", "tilt_azimuth_deg", "tilt_sigma_deg")}


class Station(_Model):
    """A camera station: its position, camera and what the field team knows of its mount."""

    name: str = Field(min_length=1, max_length=64, pattern=rf"^{NAME_PATTERN}$")
    latitude_deg: Optional[float] = Field(None, ge=-90.0, le=90.0)
    longitude_deg: Optional[float] = Field(None, ge=-180.0, le=180.0)
    altitude_m: Optional[float] = None
    enu_m: Optional[tuple[float, float, float]] = None
    camera: CameraSpec = Field(default_factory=CameraSpec)
    sensor: ResponseSettings = Field(default_factory=ResponseSettings)
    nominal_mount: NominalMount = Field(default_factory=NominalMount)

    @model_validator(mode="after")
    def _position(self):
        geo = (self.latitude_deg, self.longitude_deg, self.altitude_m)
        if self.enu_m is not None:
            if any(g is not None for g in geo):
                raise ValueError("give the position as 'enu_m' or as latitude_deg/longitude_deg/altitude_m, not both")
        elif any(g is None for g in geo):
            raise ValueError("expected a position: 'enu_m = [e, n, u]' or latitude_deg, longitude_deg and altitude_m")
        return self


# -- clouds, wind, render ------------------------------------------------------------------


class Cumulus(_Model):
    """One cumulus cloud: flat base, cauliflower top."""

    type: Literal["cumulus"] = "cumulus"
    centre_enu_m: Optional[tuple[float, float]] = None
    latitude_deg: Optional[float] = Field(None, ge=-90.0, le=90.0)
    longitude_deg: Optional[float] = Field(None, ge=-180.0, le=180.0)
    base_altitude_m: float = Field(gt=0.0, le=20000.0)
    top_altitude_m: float = Field(gt=0.0, le=20000.0)
    width_m: float = Field(gt=10.0, le=20000.0)
    seed: int = Field(0, ge=0)
    #: rounding of the lower edge: 1 undercut (the widest extent above the base), 0 sides meeting the flat base
    #: at right angles (synth.clouds.cloud_shape; default synth.clouds.DEFAULT_BASE_ROUNDING, 0.5)
    base_rounding: float = Field(DEFAULT_BASE_ROUNDING, ge=0.0, le=1.0)
    representation: Optional[Literal["surface", "volume"]] = None

    @model_validator(mode="after")
    def _check(self):
        if self.top_altitude_m <= self.base_altitude_m:
            raise ValueError(
                f"base_altitude_m ({self.base_altitude_m:g}) must be below top_altitude_m ({self.top_altitude_m:g})"
            )
        has_geo = self.latitude_deg is not None or self.longitude_deg is not None
        if self.centre_enu_m is not None and has_geo:
            raise ValueError("give the centre as 'centre_enu_m' or latitude_deg/longitude_deg, not both")
        if self.centre_enu_m is None and (self.latitude_deg is None or self.longitude_deg is None):
            raise ValueError("expected a centre: 'centre_enu_m = [e, n]' or latitude_deg and longitude_deg")
        return self


class CloudField(_Model):
    """Randomly placed, non-overlapping cumulus clouds."""

    type: Literal["field"] = "field"
    count: Optional[int] = Field(None, ge=0, le=500)
    cloud_fraction: Optional[float] = Field(None, ge=0.0, le=0.6)
    base_altitude_m: tuple[float, float] = (1000.0, 2000.0)
    #: thickness range, or give ``top_altitude_m = [lo, hi]`` instead (lo above the highest base)
    thickness_m: Optional[tuple[float, float]] = None
    top_altitude_m: Optional[tuple[float, float]] = None
    width_m: tuple[float, float] = (400.0, 1500.0)
    extent_m: float = Field(8000.0, gt=0.0)
    #: side of a square about ``centre_enu_m`` that no cloud's footprint enters (0: none); the cloud
    #: fraction counts the ring between it and ``extent_m``
    inner_extent_m: float = Field(0.0, ge=0.0)
    centre_enu_m: tuple[float, float] = (0.0, 0.0)
    gap_m: float = Field(50.0, ge=0.0)
    seed: int = Field(0, ge=0)
    #: every placed cloud's base_rounding (see Cumulus)
    base_rounding: float = Field(DEFAULT_BASE_ROUNDING, ge=0.0, le=1.0)
    representation: Optional[Literal["surface", "volume"]] = None

    @model_validator(mode="after")
    def _check(self):
        if (self.count is None) == (self.cloud_fraction is None):
            raise ValueError("give exactly one of 'count' or 'cloud_fraction'")
        if self.thickness_m is not None and self.top_altitude_m is not None:
            raise ValueError("give either 'thickness_m' or 'top_altitude_m', not both")
        if self.inner_extent_m and self.inner_extent_m + 2 * self.width_m[0] > self.extent_m:
            raise ValueError(
                f"inner_extent_m: {self.inner_extent_m:g} m leaves no room for a {self.width_m[0]:g} m cloud "
                f"inside extent_m {self.extent_m:g} m (need inner_extent_m + 2 * width_m[0] <= extent_m)"
            )
        if self.top_altitude_m is not None and self.top_altitude_m[0] <= self.base_altitude_m[1]:
            raise ValueError(
                f"top_altitude_m: lowest top ({self.top_altitude_m[0]:g}) must be above the highest base "
                f"({self.base_altitude_m[1]:g})"
            )
        for name in ("base_altitude_m", "thickness_m", "top_altitude_m", "width_m"):
            if getattr(self, name) is None:
                continue
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name}: expected a range [lo, hi] with 0 < lo <= hi, got [{lo:g}, {hi:g}]")
        return self


class LesClouds(_Model):
    """Clouds of a large-eddy simulation's liquid-water field (netCDF; :mod:`synth.les`, ``docs/les.md``).

    Every connected cloud of LWC above ``threshold_g_m3`` becomes a volume cloud with
    microphysical optics (``render.microphysics`` gives the droplet number where the file has no
    effective radius). The domain's horizontal centre goes to ``centre_enu_m``; its z = 0 to
    ``surface_altitude_m`` above sea level (default: the site's altitude), or give
    ``base_altitude_m`` to put the lowest cloud base there. ``path`` is absolute or relative to the
    working directory.
    """

    type: Literal["les"] = "les"
    path: str = Field(min_length=1)
    #: liquid water content [kg/m^3 or g/m^3, by its units]; or ql_variable [kg/kg or g/kg] x air density
    lwc_variable: Optional[str] = None
    ql_variable: Optional[str] = None
    #: effective radius [m or um, by its units]; optional
    reff_variable: Optional[str] = None
    #: air density [kg/m^3], a profile over z or a field; or a constant density_kg_m3; else the ISA's
    density_variable: Optional[str] = None
    density_kg_m3: Optional[float] = Field(None, gt=0.0, le=2.0)
    time_index: int = 0
    #: cloudy cells: LWC above this [g/m^3]
    threshold_g_m3: float = Field(0.01, gt=0.0, le=5.0)
    #: clouds of fewer cells are dropped [-]
    min_cells: int = Field(8, ge=1)
    centre_enu_m: tuple[float, float] = (0.0, 0.0)
    surface_altitude_m: Optional[float] = Field(None, ge=-500.0, le=9000.0)
    base_altitude_m: Optional[float] = Field(None, gt=0.0, le=20000.0)
    representation: Optional[Literal["volume"]] = None

    @model_validator(mode="after")
    def _check(self):
        if self.lwc_variable is not None and self.ql_variable is not None:
            raise ValueError("give either 'lwc_variable' or 'ql_variable', not both")
        if self.surface_altitude_m is not None and self.base_altitude_m is not None:
            raise ValueError("give either 'surface_altitude_m' or 'base_altitude_m', not both")
        if self.density_variable is not None and self.density_kg_m3 is not None:
            raise ValueError("give either 'density_variable' or 'density_kg_m3', not both")
        return self


CloudEntry = Annotated[Union[Cumulus, CloudField, LesClouds], Field(discriminator="type")]


class Wind(_Model):
    """Wind at cloud level (meteorological direction: where it blows from)."""

    speed_mps: float = Field(ge=0.0, le=100.0)
    direction_deg: float = Field(ge=0.0, le=360.0)

    @property
    def velocity_enu_mps(self) -> np.ndarray:
        """Velocity of the air (and the clouds) in ENU [m/s]."""
        to = math.radians(self.direction_deg + 180.0)
        return np.array([self.speed_mps * math.sin(to), self.speed_mps * math.cos(to), 0.0])


class MicrophysicsSpec(_Model):
    """Microphysical cloud optics (``render.cloud_optics = "microphysical"``; :mod:`synth.microphysics`).

    Liquid water content LWC = adiabatic_fraction x Γ_ad x (height above the base) x soft edge x
    a log-normal turbulent factor; effective radius from LWC, ``droplet_number_per_cm3`` and
    ``dispersion_k``; extinction 3 LWC / (2 ρ_w r_eff); Mie phase function and single-scattering
    albedo of water droplets.
    """

    #: droplet number concentration N [1/cm^3] (50-100 maritime, 200-1000 continental)
    droplet_number_per_cm3: float = Field(100.0, gt=0.0, le=5000.0)
    #: sub-adiabatic factor f_ad: LWC as a fraction of the adiabatic value [-]
    adiabatic_fraction: float = Field(0.7, gt=0.0, le=1.0)
    #: adiabatic LWC lapse Γ_ad [g/m^3 per km]; by default from the ISA temperature and pressure at the base
    lwc_lapse_g_m3_per_km: Optional[float] = Field(None, gt=0.0, le=5.0)
    #: k = r_v^3 / r_eff^3 of the droplet size distribution [-] (0.8 maritime, 0.67 continental)
    dispersion_k: float = Field(0.8, gt=0.2, le=1.0)
    #: standard deviation of log LWC of the turbulent variation [-]
    turbulence: float = Field(0.4, ge=0.0, le=1.5)
    #: phase function: "mie" (tabulated, Mitsuba tabphase) or "double_hg" (a fit to it, blendphase)
    phase: Literal["mie", "double_hg"] = "mie"
    #: render with HG(similarity_g) and the scattering coefficient scaled by (1 - g) / (1 - similarity_g)
    #: (first-order similarity; fewer scattering events, but no diffraction peak, cloudbow or glory);
    #: none by default [-]
    similarity_g: Optional[float] = Field(None, ge=0.0, lt=0.95)
    #: cut the Mie forward peak within this angle (delta-truncation, synth.microphysics.truncate_peak): the
    #: scattering coefficient falls by the fraction cut, most of the Monte Carlo noise goes; none by default [deg]
    peak_truncation_deg: Optional[float] = Field(None, gt=0.0, le=30.0)
    #: cosines in the tabulated phase function (default: the committed table's 32769) [-]
    table_size: Optional[int] = Field(None, ge=64, le=1_000_000)


class RenderSpec(_Model):
    """Render settings; ``size`` overrides every station's image size."""

    size: Optional[int] = Field(None, gt=0, le=16384)
    spp: int = Field(16, gt=0, le=65536)
    seed: int = Field(0, ge=0)
    max_depth: int = Field(16, ge=1, le=1024)
    representation: Literal["surface", "volume"] = "surface"
    #: diffuse reflectance of surface clouds [-]
    cloud_reflectance: float = Field(0.85, ge=0.0, le=1.0)
    #: peak extinction coefficient of volume clouds [1/m] (0.04: optical depth ~15-30 through a cumulus)
    cloud_extinction_per_m: float = Field(0.04, gt=0.0, le=10.0)
    #: single-scattering albedo of volume clouds [-]
    cloud_albedo: float = Field(0.99, ge=0.0, le=1.0)
    #: Henyey-Greenstein asymmetry of cloud droplets [-]
    cloud_g: float = Field(0.85, gt=-1.0, lt=1.0)
    #: render volume clouds with this smaller asymmetry and the scattering coefficient
    #: scaled by (1 - cloud_g) / (1 - similarity_g), keeping the transport coefficient
    #: sigma_s (1 - g) (first-order similarity relation): far fewer scattering events
    #: and about half the noise per sample; a value >= cloud_g renders cloud_g as it is [-]
    similarity_g: float = Field(0.5, ge=0.0, lt=1.0)
    #: density-grid cells across a volume cloud [-]
    volume_resolution: int = Field(64, ge=8, le=512)
    #: contrast of a pattern on surface clouds' skin (0: uniform): the reflectance is
    #: cloud_reflectance x (1 + cloud_texture x p), p in [-1, 1] a pattern of the horizontal
    #: position with wavelengths 20-160 m (synth.clouds.skin_pattern) that moves with the cloud:
    #: the mottled base of a real cumulus, which the uniform skin lacks [-]
    cloud_texture: float = Field(0.0, ge=0.0, le=0.9)
    #: optics of volume clouds: "bulk" (the default: cloud_extinction_per_m x relative density, cloud_albedo,
    #: HG(cloud_g) rendered through similarity_g) or "microphysical" (``microphysics``: adiabatic liquid
    #: water, droplet sizes, Mie phase function; synth.microphysics)
    cloud_optics: Optional[Literal["bulk", "microphysical"]] = None
    #: settings of the microphysical optics (defaults of MicrophysicsSpec when absent)
    microphysics: Optional[MicrophysicsSpec] = None
    #: remove Monte Carlo noise from each frame's radiance with OIDN before the camera response
    #: (synth.denoise; default off)
    denoise: Optional[bool] = None

    @property
    def optics(self) -> str:
        """"bulk" or "microphysical"."""
        return self.cloud_optics or "bulk"

    @property
    def microphysics_spec(self) -> MicrophysicsSpec:
        return self.microphysics or MicrophysicsSpec()


class CalibrationGrid(_Model):
    """Emissive calibration markers: a planar grid on a dark plate above one station, or free points.

    Thesis section 3.1.2.2: markers 4 cm apart, 30 cm above the camera. The grid's disks hang
    ``marker_standoff_m`` below the plate at ``height_m`` (so the plate does not hide them); truth
    lists the centres where they are drawn, at ``height_m - marker_standoff_m`` above the camera
    (``allsky_core.calibration.GridLayout.positions_enu_m``).

    ``points_enu_m = [[e, n, u], ...]`` instead places markers anywhere, in the site's ENU frame
    [m]: disks of ``marker_radius_m`` turned to face ``station``, with no plate; ids 1, 2, ... in
    the order given.
    """

    station: Optional[str] = None
    height_m: float = Field(0.30, gt=0.0)
    spacing_m: float = Field(0.04, gt=0.0)
    count: int = Field(31, ge=2, le=401)
    marker_radius_m: float = Field(0.006, gt=0.0)
    #: the grid's disks hang this far below the plate [m]
    marker_standoff_m: float = Field(0.001, ge=0.0)
    radiance: float = Field(20.0, gt=0.0)
    plate_albedo: float = Field(0.02, ge=0.0, le=1.0)
    plate_margin_m: float = Field(0.02, ge=0.0)
    points_enu_m: Optional[list[tuple[float, float, float]]] = Field(None, min_length=1, max_length=100_000)

    @model_validator(mode="after")
    def _check(self):
        if self.points_enu_m is not None:
            return self
        if self.marker_standoff_m >= self.height_m:
            raise ValueError(
                f"marker_standoff_m ({self.marker_standoff_m:g}) must be below height_m ({self.height_m:g})"
            )
        if 2 * self.marker_radius_m >= self.spacing_m:
            raise ValueError(
                f"marker_radius_m ({self.marker_radius_m:g}) must be below half of spacing_m ({self.spacing_m:g})"
            )
        return self


class Obstacle(_Model):
    """Something at a station's horizon: a building (``box``), a ``mast`` or a ``tree``.

    Position: ``centre_enu_m = [e, n]`` of its foot, in the site's ENU frame, or relative to
    ``station`` when that is given [m]; it stands from ENU height ``bottom_up_m`` to
    ``top_up_m`` (relative to the station's position when ``station`` is given) [m]. A box is
    ``width_m`` along its heading by ``depth_m`` across, turned ``heading_deg`` clockwise from
    north; a mast is a box ``width_m`` square; a tree is a trunk of ``width_m / 8`` with an
    ellipsoidal crown ``width_m`` wide over the upper half. Grey diffuse ``albedo``. Obstacles are
    ground in ``cloud_id`` and flagged in the truth's ``obstacle`` mask.
    """

    type: Literal["box", "mast", "tree"] = "box"
    station: Optional[str] = None
    centre_enu_m: tuple[float, float]
    bottom_up_m: float = 0.0
    top_up_m: float
    width_m: float = Field(gt=0.0, le=5000.0)
    depth_m: Optional[float] = Field(None, gt=0.0, le=5000.0)
    heading_deg: float = Field(0.0, ge=-360.0, le=360.0)
    albedo: float = Field(0.3, ge=0.0, le=1.0)

    @model_validator(mode="after")
    def _check(self):
        if self.top_up_m <= self.bottom_up_m:
            raise ValueError(f"top_up_m ({self.top_up_m:g}) must be above bottom_up_m ({self.bottom_up_m:g})")
        if self.depth_m is not None and self.type != "box":
            raise ValueError(f"depth_m: only a 'box' has a depth, not a {self.type!r}")
        return self


# -- the scene ----------------------------------------------------------------------------


class Scene(_Model):
    """A validated scene. Build it with :func:`load_scene`."""

    name: str = Field(min_length=1, max_length=64, pattern=rf"^{NAME_PATTERN}$")
    description: str = ""
    site: Site
    time: TimeSpec
    sky: Sky = Field(default_factory=Sky)
    ground: Ground = Field(default_factory=Ground)
    stations: list[Station] = Field(min_length=1)
    clouds: list[CloudEntry] = Field(default_factory=list)
    wind: Optional[Wind] = None
    render: RenderSpec = Field(default_factory=RenderSpec)
    calibration_grid: Optional[CalibrationGrid] = None
    obstacles: list[Obstacle] = Field(default_factory=list, max_length=1000)

    @model_validator(mode="after")
    def _check(self):
        names = [s.name for s in self.stations]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"stations: duplicate station names {sorted(dup)}")
        if self.calibration_grid is not None and self.calibration_grid.station is not None:
            if self.calibration_grid.station not in names:
                raise ValueError(
                    f"calibration_grid.station: {self.calibration_grid.station!r} is not one of {names}"
                )
        for j, o in enumerate(self.obstacles):
            if o.station is not None and o.station not in names:
                raise ValueError(f"obstacles[{j}].station: {o.station!r} is not one of {names}")
        # A random field must be placeable (non-overlapping clouds, clear of the stations).
        from synth.clouds import CloudError, place_field  # noqa: PLC0415

        for j, c in enumerate(self.clouds):
            if isinstance(c, CloudField):
                try:
                    place_field(c, [self.station_enu_m(s) for s in self.stations], self.site.altitude_m)
                except CloudError as exc:
                    raise ValueError(f"clouds[{j}]: {exc}") from None
        # A station inside a cloud (the cloud's bounding cylinder), or under the ground.
        for i, s in enumerate(self.stations):
            p = self.station_enu_m(s)
            if not np.all(np.isfinite(p)):
                raise ValueError(f"stations[{i}] ({s.name!r}): position {p.tolist()} is not finite")
            if self.ground.enabled and p[2] < -1e-6:
                raise ValueError(
                    f"stations[{i}] ({s.name!r}): the camera is {-p[2]:.3g} m below the ground (ENU up {p[2]:.3g} m "
                    "from the site altitude): it would see only the ground's underside; raise it to 0 m or more, "
                    "or set ground.enabled = false"
                )
            for j, c in enumerate(self.clouds):
                if not isinstance(c, Cumulus):
                    continue
                e, n = self.cloud_centre_enu_m(c)
                z0 = c.base_altitude_m - self.site.altitude_m
                z1 = c.top_altitude_m - self.site.altitude_m
                if z0 <= p[2] <= z1 and math.hypot(p[0] - e, p[1] - n) <= c.width_m / 2:
                    raise ValueError(
                        f"stations[{i}] ({s.name!r}) at ENU {np.round(p, 1).tolist()} m is inside clouds[{j}] "
                        f"(base {c.base_altitude_m:g} m, top {c.top_altitude_m:g} m, width {c.width_m:g} m)"
                    )
        return self

    # -- derived quantities ---------------------------------------------------------------
    def station(self, name: str) -> Station:
        for s in self.stations:
            if s.name == name:
                return s
        raise SceneError(f"stations: no station named {name!r}; expected one of {[s.name for s in self.stations]}")

    def station_enu_m(self, station: Station) -> np.ndarray:
        """Station position in the site's ENU frame [m]."""
        if station.enu_m is not None:
            return np.asarray(station.enu_m, dtype=float)
        import pymap3d  # noqa: PLC0415

        e, n, u = pymap3d.geodetic2enu(
            station.latitude_deg, station.longitude_deg, station.altitude_m,
            self.site.latitude_deg, self.site.longitude_deg, self.site.altitude_m,
        )
        return np.array([e, n, u], dtype=float)

    def enu_to_geodetic(self, enu_m) -> tuple[float, float, float]:
        """(latitude_deg, longitude_deg, altitude_m) of an ENU point."""
        import pymap3d  # noqa: PLC0415

        e, n, u = (float(x) for x in enu_m)
        lat, lon, alt = pymap3d.enu2geodetic(
            e, n, u, self.site.latitude_deg, self.site.longitude_deg, self.site.altitude_m
        )
        return float(lat), float(lon), float(alt)

    def cloud_centre_enu_m(self, cloud: Cumulus) -> tuple[float, float]:
        """Horizontal ENU centre of a cumulus [m]."""
        if cloud.centre_enu_m is not None:
            return float(cloud.centre_enu_m[0]), float(cloud.centre_enu_m[1])
        import pymap3d  # noqa: PLC0415

        e, n, _ = pymap3d.geodetic2enu(
            cloud.latitude_deg, cloud.longitude_deg, cloud.base_altitude_m,
            self.site.latitude_deg, self.site.longitude_deg, self.site.altitude_m,
        )
        return float(e), float(n)

    def camera(self, station: Station, size: int | None = None) -> Camera:
        """The true camera of a station, optionally at another square image size."""
        size = size or self.render.size
        spec = station.camera if size is None else station.camera.with_size(size)
        return spec.to_camera()

    @property
    def frames_utc(self) -> list[_dt.datetime]:
        return self.time.frames_utc

    def sun(self, utc: _dt.datetime) -> tuple[float, float]:
        """Sun (zenith_deg, azimuth_deg) at ``utc``: given, or pvlib's SPA (apparent zenith)."""
        if self.time.sun is not None:
            return float(self.time.sun.zenith_deg), float(self.time.sun.azimuth_deg) % 360.0
        return solar_position(utc, self.site.latitude_deg, self.site.longitude_deg, self.site.altitude_m)

    def sun_direction_enu(self, utc: _dt.datetime) -> np.ndarray:
        zen, az = self.sun(utc)
        return enu_from_zenith_azimuth(math.radians(zen), math.radians(az))

    def to_dict(self) -> dict:
        """Plain dict (TOML-able: no None values)."""
        return _drop_none(self.model_dump(mode="json"))

    def to_toml(self) -> str:
        import tomli_w  # noqa: PLC0415

        return tomli_w.dumps(self.to_dict())


def scale_cameras(scene: "Scene", factor: float) -> "Scene":
    """The scene with every station's image ``factor`` times the size, aspect ratio kept
    (:meth:`CameraSpec.scaled`): a 5184 x 3456 campaign camera rendered at 648 x 432 with 0.125.

    The sensor is binned with it: full well and gain times the pixels binned, read noise times
    their square root, so the image's noise is that of the full-size image downscaled (as the
    8x copies of the real pair are)."""
    d = scene.model_dump(mode="json")
    for st, s in zip(d["stations"], scene.stations):
        st["camera"] = s.camera.scaled(factor).model_dump(mode="json")
        w0, h0 = s.camera.image_size()
        w1, h1 = st["camera"]["width"], st["camera"]["height"]
        # each new pixel bins (w0 h0) / (w1 h1) of the sensor's: its full well, read noise and
        # gain are those of the binned pixels, so the noise is that of the full image downscaled
        n = (w0 * h0) / (w1 * h1)
        sen = st["sensor"]
        sen["full_well_e"] = sen["full_well_e"] * n
        sen["read_noise_e"] = sen["read_noise_e"] * math.sqrt(n)
        if sen.get("gain_e_per_dn") is not None:
            sen["gain_e_per_dn"] = sen["gain_e_per_dn"] * n
    return load_scene(d)


def _drop_none(x):
    if isinstance(x, dict):
        return {k: _drop_none(v) for k, v in x.items() if v is not None}
    if isinstance(x, (list, tuple)):
        return [_drop_none(v) for v in x]
    return x


def _format_validation_error(exc: ValidationError, origin: str) -> str:
    lines = []
    for err in exc.errors():
        # Tagged unions put the tag into the path (clouds[0].cumulus.width_m): it names the kind.
        loc = ".".join(
            f"[{p}]" if isinstance(p, int) else str(p) for p in err["loc"]
        ).replace(".[", "[")
        msg = err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        if err["type"] == "string_pattern_mismatch":
            msg = ("expected a name of letters, digits, '_' and '-' starting with a letter or digit "
                   "(no '.', '/' or spaces; it becomes a folder name)")
        elif err["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling; unknown keys are not allowed)"
        elif err["type"] == "missing":
            msg = "required field is missing"
        got = err.get("input")
        if err["type"] not in ("missing", "extra_forbidden", "value_error") and not isinstance(got, (dict, list)):
            msg += f" (got {got!r})"
        lines.append(f"{loc or '<scene>'}: {msg}")
    return f"{origin}: invalid scene:\n  " + "\n  ".join(lines)


def _deep_merge(base: dict, upd: dict) -> dict:
    out = dict(base)
    for k, v in upd.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


_RENDER_SHORTCUTS = ("size", "spp", "seed", "max_depth", "representation")


def apply_overrides(data: dict, **overrides) -> dict:
    """Apply overrides to a scene dict.

    ``size``, ``spp``, ``seed``, ``max_depth`` and ``representation`` set the
    ``render`` section; ``a__b=value`` sets the nested key ``a.b``; any other
    key replaces (dicts: deep-merges into) the top-level section of that name.
    ``None`` values are ignored.
    """
    data = copy.deepcopy(data)
    for key, value in overrides.items():
        if value is None:
            continue
        if key in _RENDER_SHORTCUTS:
            data.setdefault("render", {})[key] = value
        elif "__" in key:
            parts = key.split("__")
            d = data
            for p in parts[:-1]:
                d = d.setdefault(p, {})
                if not isinstance(d, dict):
                    raise SceneError(f"override {key}: {p!r} is not a section")
            d[parts[-1]] = value
        elif isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = _deep_merge(data[key], value)
        else:
            data[key] = value
    return data


def resolve_scene_path(name: str | pathlib.Path) -> pathlib.Path:
    """Path of a scene file, or of the built-in scene ``scenes/<name>.toml``."""
    p = pathlib.Path(name)
    if p.suffix == ".toml" or p.exists():
        return p
    builtin = SCENES_DIR / f"{name}.toml"
    if builtin.exists():
        return builtin
    available = sorted(x.stem for x in SCENES_DIR.glob("*.toml"))
    raise SceneError(f"scene {str(name)!r}: no such file and no built-in scene of that name (built-in: {available})")


def read_scene_dict(source) -> tuple[dict, str]:
    """The raw dict of a scene source and a label naming where it came from."""
    if isinstance(source, Scene):
        return source.model_dump(mode="json"), f"scene {source.name!r}"
    if isinstance(source, dict):
        return copy.deepcopy(source), "scene dict"
    if isinstance(source, (str, pathlib.Path)):
        path = resolve_scene_path(source)
        try:
            text = path.read_bytes().decode("utf-8")
        except FileNotFoundError:
            raise SceneError(f"{path}: scene file not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise SceneError(f"{path}: cannot read the scene file ({exc})") from None
        try:
            return tomllib.loads(text), str(path)
        except tomllib.TOMLDecodeError as exc:
            raise SceneError(f"{path}: not a valid TOML file ({exc})") from None
    raise SceneError(f"scene: expected a path, a built-in scene name or a dict, got {type(source).__name__}")


def load_scene(source, **overrides) -> Scene:
    """Load and validate a scene.

    Parameters
    ----------
    source : str, pathlib.Path, dict or Scene
        A TOML file, the name of a built-in scene (``scenes/<name>.toml``), or
        a dict with the structure of the TOML file.
    **overrides
        See :func:`apply_overrides` (e.g. ``size=128, spp=4``).

    Returns
    -------
    Scene

    Raises
    ------
    SceneError
        Unreadable file, invalid TOML, or a field that does not validate; the
        message names the file and the field path.
    """
    data, origin = read_scene_dict(source)
    if not isinstance(data, dict):
        raise SceneError(f"{origin}: expected a table at the top level")
    data = apply_overrides(data, **overrides)
    try:
        return Scene.model_validate(data)
    except ValidationError as exc:
        raise SceneError(_format_validation_error(exc, origin)) from None
    except InputError as exc:
        raise SceneError(f"{origin}: {exc}") from None
