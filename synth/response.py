"""Camera response: linear radiance -> 8-bit sRGB sky image.

The renderer produces linear RGB radiance; a real all-sky camera turns it
into an 8-bit, gamma-encoded, noisy image in which the sun is a saturated,
bloomed blob ("the high intensity of light from the sun shows up in the image
as a bright, saturated region", thesis Sec. 2.3, around eq. 2.6). This module
is the one boundary where floats become ``uint8`` (``docs/conventions.md``).

Pipeline of :func:`apply_response`, with units
-----------------------------------------------
1. **Vignetting and housing** ``V(u, v)`` in [0, 1] [-]: relative illumination of the
   focal plane (optical, so applied before charge is collected):
   ``cos^p θ`` (``"cos4"``, natural vignetting of a fixed-pupil lens; θ is
   the angle from the optical axis) or ``1 + a1 ρ² + a2 ρ⁴ + …``
   (``"polynomial"``, ρ = radius / image-circle radius), times the edge of
   a housing (``housing_radius``): a dome ring or lens hood that cuts off the
   outer image circle over ``housing_width`` (a logistic edge in ρ), leaving
   ``housing_transmission`` beyond it (the dim rim of a real all-sky camera).
2. **Exposure** ``k`` [e⁻ per radiance unit]: ``k = full_well_e · 2^EV``,
   so at EV 0 a radiance of 1.0 just fills the well. With auto exposure the
   ``auto_exposure_percentile`` of the brightest channel (or luminance) of
   ``V · L`` over the image circle lands at ``auto_exposure_target ·
   full_well_e``. A bracket member ``exposure_offset_ev`` stops away
   multiplies ``k`` by ``2^offset`` (``bracket_ev``: the metering of the
   base exposure, then fixed steps, as a camera's auto-exposure bracketing).
   Expected photo-electrons ``μ = k · V · L`` [e⁻].
3. **Shot noise**: collected charge ``n ~ Poisson(μ)`` [e⁻].
4. **Full well and bloom**: charge above ``full_well_e`` [e⁻] cannot stay in
   the pixel. A fraction ``bloom_spill_fraction`` of the excess spills into
   neighbouring pixels, filling them up to full well (``"column"``: along
   the CCD column, half up and half down, as in a sensor without
   anti-blooming drain; ``"radial"``: into the nearest unsaturated pixels in
   rings of increasing distance, within ``bloom_max_radius_px``); the rest
   is removed by the anti-blooming drain. Charge is conserved:
   ``Σ n_before = Σ n_after + drained + lost off the sensor edge``.
5. **Read noise**: ``+ N(0, read_noise_e²)`` [e⁻] at read-out.
6. **ADC**: ``DN = clip(round(n / gain_e_per_dn), 0, 2^adc_bits − 1)`` [DN].
7. **Normalise**: ``linear = min(DN / white_dn, 1)`` with
   ``white_dn = min(full_well_e / gain_e_per_dn, 2^adc_bits − 1)`` [-].
7b. **Colour**: white-balance gains per channel (divided by the smallest, so
   clipped highlights stay white), then the camera's colour
   matrix ``M`` (output RGB = M · camera RGB, row-major ``colour_matrix``),
   clipped to [0, 1] [-]: a camera's own rendering of colour (its sensor
   primaries and the balance its firmware picks), not the renderer's sRGB.
8. **sRGB OETF** (IEC 61966-2-1) if ``srgb``; else identity [-].
9. **8-bit**: ``floor(255 · v + 0.5)`` (round half up, never a bare
   ``astype``) [DN]; pixels outside the image circle are exactly 0.

Each RGB channel is treated as its own photosite plane (no Bayer mosaic and
no demosaicing), with the same full well, gain and noise. The random stream
is a numpy PCG64 generator seeded by ``(noise_seed, seed)``: the same pair
gives the same image bit for bit (for a given numpy version).

Shot noise and read noise compose to the Poisson-Gaussian model of EMVA 1288
(European Machine Vision Association, *Standard for Characterization of Image
Sensors and Cameras*, release 4.0, 2021): ``var(n) = μ + σ_read²`` [e⁻²],
i.e. ``var(DN) = (μ + σ_read²) / K² + 1/12`` with ``K = gain_e_per_dn``.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from allsky_core.errors import ImageShapeError, InputError

__all__ = [
    "ResponseSettings",
    "ResponseSettingsError",
    "apply_response",
    "expected_electrons",
    "exposure_scale",
    "vignetting_factor",
    "housing_factor",
    "colour_transform",
    "add_shot_noise",
    "add_read_noise",
    "clip_and_bloom",
    "bloom_column",
    "bloom_radial",
    "digitize",
    "srgb_encode",
    "srgb_decode",
    "quantize_8bit",
    "invert_response",
    "noise_rng",
]

#: Rec. 709 / sRGB luminance weights [-].
_LUMA = np.array([0.2126, 0.7152, 0.0722])


#: Stored value of an unlimited ``bloom_max_radius_px`` [px].
_UNLIMITED_RADIUS_PX = 1e9


class ResponseSettingsError(InputError):
    """The camera-response settings (``[stations.sensor]``) are invalid."""


class ResponseSettings(BaseModel):
    """Camera-response settings, the ``[stations.sensor]`` table of a scene.

    Frozen and validated; unknown keys are rejected. Build it with
    ``ResponseSettings(**table)`` or :meth:`from_dict` (which raises
    :class:`ResponseSettingsError`, an :class:`InputError`, naming the field).

    Exposure is either fixed (``exposure_ev``) or automatic
    (``auto_exposure_percentile``, the default); giving ``exposure_ev`` alone
    selects fixed exposure, giving both is an error.

    Attributes
    ----------
    exposure_ev : float or None
        Fixed exposure [stops]: ``k = full_well_e · 2^exposure_ev`` e⁻ per
        radiance unit, i.e. radiance ``2^-exposure_ev`` fills the well.
    auto_exposure_percentile : float or None
        Percentile (0-100] of the metered value over the image circle that
        is placed at ``auto_exposure_target`` [%].
    auto_exposure_target : float
        Level for that percentile, as a fraction of full well [-].
    auto_exposure_metric : {"max", "luminance"}
        Metered value per pixel: brightest channel, or Rec. 709 luminance.
    full_well_e : float
        Full-well capacity [e⁻].
    gain_e_per_dn : float or None
        Conversion gain [e⁻/DN]; None: ``full_well_e / (2^adc_bits − 1)``.
    adc_bits : int
        ADC resolution [bit].
    read_noise_e : float
        Read-noise standard deviation [e⁻].
    noise : bool
        Simulate shot and read noise.
    noise_seed : int
        Seed of the noise stream (combined with the ``seed`` argument).
    bloom : {"none", "column", "radial"} (True -> "radial", False -> "none")
        How excess charge spreads from saturated pixels.
    bloom_spill_fraction : float
        Fraction of the excess charge that spills; the rest is drained [-].
        With auto exposure a sub-pixel sun holds ~1e5 x full well, scaling
        with the pixel count, so the blob covers a fixed fraction of the
        image whatever its size: 0.001 gives a saturated sun about 8-13 %
        of the image-circle diameter across (blue channel largest, as it has
        least room left above a blue sky), like the glare-and-bloom disc of
        real all-sky images.
    bloom_max_radius_px : float
        Radial bloom reaches at most this far from the saturated region [px];
        charge with no room within it is drained. Default, None or inf: no
        limit (stored as 1e9, finite, so TOML and JSON keep it).
    vignetting : {"none", "cos4", "polynomial"}
        Relative-illumination model.
    vignetting_cos_power : float
        Exponent p of ``cos^p θ`` for ``"cos4"`` [-].
    vignetting_coeffs : tuple of float
        ``a1, a2, …`` of ``1 + a1 ρ² + a2 ρ⁴ + …`` for ``"polynomial"`` [-].
    srgb : bool
        Apply the sRGB OETF (else a linear 8-bit image).
    format : {"png", "jpeg"}
        File format of the 8-bit image.
    jpeg_quality : int
        JPEG quality 1-100.
    bit_depth : {8}
        Bits per channel of the output image [bit].
    white_balance : (float, float, float)
        Gains on R, G, B after the ADC, relative: divided by the smallest [-].
    colour_matrix : tuple of 9 float
        Camera RGB -> output RGB, row-major, after white balance; () for the identity [-].
    housing_radius : float or None
        Normalised radius ρ of a housing edge over the image circle; None: no housing [-].
    housing_width : float
        Width of that edge (logistic scale in ρ) [-].
    housing_transmission : float
        Light left beyond the edge [-].
    bracket_ev : tuple of float
        Exposure offsets of an exposure bracket [stops]; () for one image per frame.
    exposure_time_s : float or None
        Exposure time of the base (offset 0) exposure [s]; members get
        ``exposure_time_s · 2^offset``; EXIF and ``observation.json`` name the nearest
        third-stop shutter speed (``synth.render.nominal_shutter_s``).
    f_number, iso : float, int or None
        EXIF ``FNumber`` and ``ISOSpeedRatings``.
    camera_make, camera_model : str
        EXIF ``Make`` and ``Model``.
    clock_utc_offset_h : float
        The camera clock's offset from UTC [h]: EXIF ``DateTimeOriginal`` and
        bracket file names are in that local time (WAHRSIS: +8, Singapore).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)

    exposure_ev: float | None = Field(default=None, ge=-40.0, le=40.0, allow_inf_nan=False)
    auto_exposure_percentile: float | None = Field(default=99.0, gt=0.0, le=100.0)
    auto_exposure_target: float = Field(default=0.8, gt=0.0, le=1.0)
    auto_exposure_metric: Literal["max", "luminance"] = "max"
    full_well_e: float = Field(default=10000.0, gt=0.0, allow_inf_nan=False)
    gain_e_per_dn: float | None = Field(default=None, gt=0.0, allow_inf_nan=False)
    adc_bits: int = Field(default=12, ge=8, le=16)
    read_noise_e: float = Field(default=3.0, ge=0.0, allow_inf_nan=False)
    noise: bool = True
    noise_seed: int = Field(default=0, ge=0)
    bloom: Literal["none", "column", "radial"] = "radial"
    bloom_spill_fraction: float = Field(default=0.001, ge=0.0, le=1.0)
    bloom_max_radius_px: float = Field(default=_UNLIMITED_RADIUS_PX, gt=0.0, allow_inf_nan=False)
    vignetting: Literal["none", "cos4", "polynomial"] = "none"
    vignetting_cos_power: float = Field(default=4.0, ge=0.0, allow_inf_nan=False)
    vignetting_coeffs: tuple[float, ...] = Field(default=(), max_length=6)
    srgb: bool = True
    format: Literal["png", "jpeg"] = "png"
    jpeg_quality: int = Field(default=95, ge=1, le=100)
    bit_depth: Literal[8] = 8
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)
    colour_matrix: tuple[float, ...] = Field(default=(), max_length=9)
    housing_radius: float | None = Field(default=None, gt=0.0, le=2.0)
    housing_width: float = Field(default=0.01, gt=0.0, le=1.0)
    housing_transmission: float = Field(default=0.0, ge=0.0, le=1.0)
    bracket_ev: tuple[float, ...] = Field(default=(), max_length=9)
    exposure_time_s: float | None = Field(default=None, gt=0.0, le=3600.0)
    f_number: float | None = Field(default=None, gt=0.0, le=128.0)
    iso: int | None = Field(default=None, gt=0, le=409600)
    camera_make: str = Field(default="", max_length=64)
    camera_model: str = Field(default="", max_length=64)
    clock_utc_offset_h: float = Field(default=0.0, ge=-14.0, le=14.0)

    @model_validator(mode="before")
    @classmethod
    def _normalise(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        d = dict(data)
        if d.get("exposure_ev") is not None:
            if d.get("auto_exposure_percentile") is not None:
                raise ValueError(
                    "give either exposure_ev (fixed) or auto_exposure_percentile (auto), not both: "
                    f"exposure_ev={d['exposure_ev']!r}, auto_exposure_percentile={d['auto_exposure_percentile']!r}"
                )
            d["auto_exposure_percentile"] = None
        radius = d.get("bloom_max_radius_px", 0.0)
        if radius is None or (isinstance(radius, float) and radius == math.inf):
            d["bloom_max_radius_px"] = _UNLIMITED_RADIUS_PX
        if isinstance(d.get("bloom"), bool):
            d["bloom"] = "radial" if d["bloom"] else "none"
        if isinstance(d.get("format"), str) and d["format"].lower() == "jpg":
            d["format"] = "jpeg"
        return d

    @model_validator(mode="after")
    def _check(self) -> "ResponseSettings":
        if self.exposure_ev is None and self.auto_exposure_percentile is None:
            raise ValueError("exposure: set exposure_ev (fixed) or auto_exposure_percentile (auto)")
        if self.vignetting == "polynomial" and not self.vignetting_coeffs:
            raise ValueError("vignetting='polynomial' needs vignetting_coeffs (a1, a2, ...)")
        if self.colour_matrix and len(self.colour_matrix) != 9:
            raise ValueError(f"colour_matrix: expected 9 values (3 x 3, row-major), got {len(self.colour_matrix)}")
        if any(not (0.0 < g <= 16.0) for g in self.white_balance):
            raise ValueError(f"white_balance: expected three gains in (0, 16], got {list(self.white_balance)}")
        if len(set(self.bracket_ev)) != len(self.bracket_ev):
            raise ValueError(f"bracket_ev: expected distinct exposure offsets, got {list(self.bracket_ev)}")
        if self.bracket_ev and self.exposure_time_s is None:
            raise ValueError("bracket_ev needs exposure_time_s (the base exposure's EXIF ExposureTime [s])")
        if any(abs(e) > 20 for e in self.bracket_ev):
            raise ValueError(f"bracket_ev: expected offsets within +-20 stops, got {list(self.bracket_ev)}")
        if self.gain_e_per_dn is not None and self.full_well_e / self.gain_e_per_dn < 1.0:
            raise ValueError(
                f"full_well_e / gain_e_per_dn = {self.full_well_e / self.gain_e_per_dn:g} DN; "
                "expected at least 1 DN at full well"
            )
        return self

    # -- construction helpers -------------------------------------------------------
    @classmethod
    def from_dict(cls, table: dict | None) -> "ResponseSettings":
        """Build from a ``[stations.sensor]`` table; None or {} gives the defaults.

        Raises
        ------
        ResponseSettingsError
            A field is unknown or out of range (the message names it).
        """
        try:
            return cls.model_validate(dict(table or {}))
        except ValidationError as exc:
            problems = "; ".join(
                f"{'.'.join(str(p) for p in err['loc']) or 'sensor'}: {err['msg']} (got {err.get('input')!r})"
                for err in exc.errors()
            )
            raise ResponseSettingsError(f"invalid [stations.sensor] settings: {problems}") from exc

    def to_dict(self) -> dict:
        """Plain-JSON dict of every field (round-trips through :meth:`from_dict`)."""
        d = self.model_dump(mode="json")
        if d["exposure_ev"] is None:
            del d["exposure_ev"]
        else:
            del d["auto_exposure_percentile"]
        return d

    # -- derived values ---------------------------------------------------------------
    @property
    def dn_max(self) -> int:
        """Largest ADC output [DN]."""
        return (1 << self.adc_bits) - 1

    @property
    def gain(self) -> float:
        """Conversion gain actually used [e⁻/DN]."""
        return self.gain_e_per_dn if self.gain_e_per_dn is not None else self.full_well_e / self.dn_max

    @property
    def white_dn(self) -> float:
        """ADC value mapped to 1.0 (full well or ADC ceiling, whichever is lower) [DN]."""
        return min(self.full_well_e / self.gain, float(self.dn_max))


# ------------------------------------------------------------------------------------
# Step helpers (public so that tests and studies can use each stage alone)
# ------------------------------------------------------------------------------------
def noise_rng(settings: ResponseSettings, seed: int | None = None) -> np.random.Generator:
    """The noise generator for ``(settings.noise_seed, seed)`` (PCG64).

    Parameters
    ----------
    settings : ResponseSettings
        Supplies ``noise_seed``.
    seed : int or None
        Extra seed (frame, station, study member) [-]; must be >= 0.
    """
    entropy = [int(settings.noise_seed)]
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise InputError(f"seed must be a non-negative integer or None, got {seed!r}")
        entropy.append(int(seed))
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(entropy)))


def _lens_of(lens: Any) -> Any:
    """Accept a Lens, a Camera (``.lens``) or a Calibration (``.camera.lens``)."""
    cam = getattr(lens, "camera", lens)
    return getattr(cam, "lens", cam)


def _lens_geometry(lens: Any, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angle from the axis θ [rad], normalised radius ρ [-] and valid mask for a lens."""
    lens = _lens_of(lens)
    h, w = shape
    if (getattr(lens, "height", h), getattr(lens, "width", w)) != (h, w):
        raise ImageShapeError(
            f"radiance has shape {(h, w)} but the lens is {lens.height}x{lens.width} (height x width)"
        )
    v, u = np.mgrid[0:h, 0:w].astype(float)
    r = np.hypot(u - lens.cx, v - lens.cy)
    theta = np.asarray(lens.theta(r), dtype=float)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(theta) & (theta <= lens.theta_max_rad + 1e-9)
    rho = r / float(lens.radius_px)
    return theta, rho, valid


def vignetting_factor(
    settings: ResponseSettings,
    shape: tuple[int, int],
    *,
    lens: Any = None,
    zenith_rad: np.ndarray | None = None,
    valid_mask: np.ndarray | None = None,
) -> np.ndarray:
    """Relative illumination ``V`` of the focal plane, shape (H, W), in [0, 1] [-].

    Parameters
    ----------
    settings : ResponseSettings
        ``vignetting``, ``vignetting_cos_power``, ``vignetting_coeffs``.
    shape : (int, int)
        Image (H, W) [px].
    lens : allsky_core.Lens or Camera, optional
        Gives θ and ρ exactly; otherwise ρ comes from ``valid_mask`` (centroid
        and equal-area radius of the image circle) or the image centre and
        half the shorter side.
    zenith_rad : ndarray of shape (H, W), optional
        Angle from the optical axis per pixel [rad]; needed by ``"cos4"``
        unless ``lens`` is given.
    valid_mask : ndarray of bool, shape (H, W), optional
        Image circle.

    Notes
    -----
    ``"cos4"`` is ``max(cos θ, 0)^p``: the natural (cos⁴) fall-off of a lens
    with a fixed entrance pupil. Fisheye lenses largely cancel it by pupil
    shift, so ``"polynomial"`` fitted to a flat field suits them better.
    The result is normalised to 1 on the axis and clipped to [0, 1].
    """
    h, w = shape
    if settings.vignetting == "none":
        return np.ones((h, w))
    theta = rho = None
    if lens is not None:
        theta, rho, _ = _lens_geometry(lens, shape)
    if settings.vignetting == "cos4":
        if theta is None:
            if zenith_rad is None:
                raise InputError("vignetting='cos4' needs the lens or a zenith_rad map (angle from the axis)")
            theta = np.asarray(zenith_rad, dtype=float)
            if theta.shape != (h, w):
                raise ImageShapeError(f"zenith_rad must have shape {(h, w)}, got {theta.shape}")
        c = np.clip(np.cos(np.nan_to_num(theta, nan=np.pi / 2)), 0.0, 1.0)
        return c ** settings.vignetting_cos_power
    # polynomial in rho
    if rho is None:
        rho = _rho_from_mask((h, w), valid_mask)
    rho2 = rho * rho
    out = np.ones((h, w))
    term = np.ones((h, w))
    for a in settings.vignetting_coeffs:
        term = term * rho2
        out = out + a * term
    return np.clip(out, 0.0, 1.0)


def housing_factor(
    settings: ResponseSettings, shape: tuple[int, int], *, lens: Any = None, valid_mask: np.ndarray | None = None
) -> np.ndarray:
    """Light let through by the housing edge, shape (H, W), in [0, 1] [-] (1 without a housing).

    ``t + (1 - t) / (1 + exp((ρ - ρ_h) / w))`` with ρ the normalised radius (from the lens, else
    the image circle's equal-area radius), ρ_h = ``housing_radius``, w = ``housing_width`` and
    t = ``housing_transmission``.
    """
    h, w = shape
    if settings.housing_radius is None:
        return np.ones((h, w))
    if lens is not None:
        _, rho, _ = _lens_geometry(lens, shape)
    else:
        rho = _rho_from_mask(shape, valid_mask)
    t = settings.housing_transmission
    with np.errstate(over="ignore"):
        edge = 1.0 / (1.0 + np.exp((rho - settings.housing_radius) / settings.housing_width))
    return t + (1.0 - t) * edge


def _rho_from_mask(shape, valid_mask):
    h, w = shape
    v, u = np.mgrid[0:h, 0:w].astype(float)
    if valid_mask is not None and np.any(valid_mask):
        m = np.asarray(valid_mask, dtype=bool)
        cy, cx = float(v[m].mean()), float(u[m].mean())
        radius = math.sqrt(m.sum() / math.pi)
    else:
        cy, cx = (h - 1) / 2.0, (w - 1) / 2.0
        radius = min(h, w) / 2.0
    return np.hypot(u - cx, v - cy) / radius


def colour_transform(linear: np.ndarray, settings: ResponseSettings) -> np.ndarray:
    """White balance and colour matrix on normalised linear values (H, W, 3), clipped to [0, 1] [-].

    The gains are divided by the smallest, as raw converters do, so a pixel clipped in every
    channel stays white (a saturated sun is 255, 255, 255, not tinted by the balance).
    """
    out = np.asarray(linear, dtype=float)
    wb = np.asarray(settings.white_balance, dtype=float)
    wb = wb / wb.min()
    if np.any(wb != 1.0):
        out = out * wb
    if settings.colour_matrix:
        out = out @ np.asarray(settings.colour_matrix, dtype=float).reshape(3, 3).T
    return np.clip(out, 0.0, 1.0)


def exposure_scale(
    irradiance: np.ndarray, settings: ResponseSettings, valid_mask: np.ndarray | None = None
) -> tuple[float, dict]:
    """Exposure ``k`` [e⁻ per radiance unit] and how it was chosen.

    Parameters
    ----------
    irradiance : ndarray of shape (H, W, 3)
        Vignetted linear radiance ``V · L`` [radiance unit].
    settings : ResponseSettings
        Exposure fields.
    valid_mask : ndarray of bool, shape (H, W), optional
        Pixels metered by auto exposure (the image circle).

    Returns
    -------
    k : float
        Exposure [e⁻ per radiance unit].
    info : dict
        ``exposure_mode`` ("fixed" | "auto" | "auto_fallback"), ``exposure_ev``
        [stops], ``exposure_scale_e_per_unit``, and for auto exposure the
        percentile, the metered value at it [radiance unit] and the target [e⁻].
        A black image (percentile value 0) falls back to EV 0.
    """
    fw = settings.full_well_e
    if settings.auto_exposure_percentile is None:
        ev = float(settings.exposure_ev)
        k = fw * 2.0**ev
        return k, {"exposure_mode": "fixed", "exposure_ev": ev, "exposure_scale_e_per_unit": k}
    if settings.auto_exposure_metric == "max":
        metered = irradiance.max(axis=-1)
    else:
        metered = irradiance @ _LUMA
    values = metered[valid_mask] if valid_mask is not None else metered.ravel()
    p = settings.auto_exposure_percentile
    level = float(np.percentile(values, p)) if values.size else 0.0
    target_e = settings.auto_exposure_target * fw
    info: dict[str, Any] = {
        "auto_exposure_percentile": p,
        "auto_exposure_metric": settings.auto_exposure_metric,
        "auto_exposure_value": level,
        "auto_exposure_target_e": target_e,
    }
    if not (level > 0.0 and math.isfinite(level)):
        k = fw
        info.update(exposure_mode="auto_fallback", exposure_ev=0.0, exposure_scale_e_per_unit=k)
        return k, info
    k = target_e / level
    info.update(exposure_mode="auto", exposure_ev=math.log2(k / fw), exposure_scale_e_per_unit=k)
    return k, info


def expected_electrons(
    radiance: np.ndarray,
    settings: ResponseSettings,
    *,
    valid_mask: np.ndarray | None = None,
    lens: Any = None,
    zenith_rad: np.ndarray | None = None,
) -> tuple[np.ndarray, dict]:
    """Noise-free photo-electrons ``μ = k · V · L`` [e⁻], shape (H, W, 3), float64.

    Steps 1-2 of :func:`apply_response`; pixels outside ``valid_mask`` get 0.
    Returns ``(mu, info)`` with the exposure info of :func:`exposure_scale`.
    """
    rad, mask = _check_inputs(radiance, valid_mask, lens)
    vig = vignetting_factor(settings, rad.shape[:2], lens=lens, zenith_rad=zenith_rad, valid_mask=mask)
    irr = rad * vig[..., None]
    k, info = exposure_scale(irr, settings, mask)
    return irr * k, info


#: Above this expected count [e⁻] shot noise (relative 1e-6) is not drawn: numpy's
#: Poisson sampler refuses huge means, and such pixels saturate anyway.
_POISSON_MAX_E = 1e12


def add_shot_noise(mu_e: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Poisson photo-electron counts for expected counts ``mu_e`` [e⁻] (float64).

    Means above 1e12 e⁻ (far beyond any full well) are kept as they are.
    """
    lam = np.clip(mu_e, 0.0, None)
    n = rng.poisson(np.minimum(lam, _POISSON_MAX_E)).astype(np.float64)
    return np.where(lam > _POISSON_MAX_E, lam, n)


def add_read_noise(charge_e: np.ndarray, read_noise_e: float, rng: np.random.Generator) -> np.ndarray:
    """Charge plus Gaussian read noise of standard deviation ``read_noise_e`` [e⁻]."""
    if read_noise_e <= 0.0:
        return np.asarray(charge_e, dtype=np.float64)
    return charge_e + rng.normal(0.0, read_noise_e, size=np.shape(charge_e))


def bloom_column(excess_e: np.ndarray, charge_e: np.ndarray, full_well_e: float) -> tuple[np.ndarray, float]:
    """Spill excess charge along columns (axis 0), half up and half down.

    Charge travels through saturated pixels and fills the first pixels with
    room, up to full well, like a CCD column without anti-blooming drain.

    Parameters
    ----------
    excess_e : ndarray of shape (H, ...)
        Charge to spill from each pixel [e⁻] (>= 0).
    charge_e : ndarray of shape (H, ...)
        Charge held, each <= full well [e⁻]; updated copy returned.
    full_well_e : float
        Full-well capacity [e⁻].

    Returns
    -------
    charge_e : ndarray
        Charge after spilling [e⁻].
    lost_edge_e : float
        Charge that ran off the top or bottom edge [e⁻].
    """
    q = np.array(charge_e, dtype=np.float64, copy=True)
    ex = np.asarray(excess_e, dtype=np.float64)
    h = q.shape[0]
    cols = np.nonzero(ex.reshape(h, -1).sum(axis=0) > 0)[0]
    if cols.size == 0:
        return q, 0.0
    q2 = q.reshape(h, -1)
    sub = q2[:, cols].copy()
    half = ex.reshape(h, -1)[:, cols] * 0.5
    lost = 0.0
    for order in (range(h), range(h - 1, -1, -1)):  # downward pass, then upward pass
        carry = np.zeros(cols.size)
        for i in order:
            carry += half[i]
            room = full_well_e - sub[i]
            take = np.minimum(carry, np.maximum(room, 0.0))
            sub[i] += take
            carry -= take
        lost += float(carry.sum())
    q2[:, cols] = sub
    return q2.reshape(q.shape), lost


#: Rounds of settling isolated blobs and merging touching ones before the
#: region-by-region fallback of :func:`bloom_radial`.
_BLOOM_MAX_ROUNDS = 8


def _fill_rings(key: np.ndarray, dist: np.ndarray, room: np.ndarray, amount: np.ndarray) -> np.ndarray:
    """Charge given to each candidate pixel when every group fills its rings in order.

    Parameters
    ----------
    key : ndarray of int, shape (N,)
        Group (saturated region) of each candidate pixel, 0..G-1.
    dist : ndarray of float, shape (N,)
        Distance of the pixel from its region [px].
    room : ndarray of float, shape (N,)
        Room left in the pixel [e⁻].
    amount : ndarray of float, shape (G,)
        Charge each group has to place [e⁻].

    Returns
    -------
    ndarray of float, shape (N,)
        Charge given to each pixel [e⁻]: whole rings (equal ``key`` and
        ``dist``) are filled nearest first, the last one by the same fraction
        of each pixel's room.
    """
    give = np.zeros(room.shape)
    if room.size == 0:
        return give
    order = np.lexsort((dist, key))
    k, d, rm = key[order], dist[order], room[order]
    new_ring = np.r_[True, (np.diff(k) != 0) | (np.diff(d) > 1e-9)]
    ring_start = np.flatnonzero(new_ring)
    ring_key = k[ring_start]
    ring_room = np.add.reduceat(rm, ring_start)
    cum = np.cumsum(ring_room)
    # room of earlier rings of the same group
    group_first = np.r_[True, np.diff(ring_key) != 0]
    offset = np.maximum.accumulate(np.where(group_first, cum - ring_room, 0.0))
    before = cum - ring_room - offset
    frac = np.clip((amount[ring_key] - before) / ring_room, 0.0, 1.0)
    ring_of = np.cumsum(new_ring) - 1
    give[order] = rm * frac[ring_of]
    return give


def _bloom_region(
    q: np.ndarray, region: np.ndarray, bbox: tuple[slice, slice], amount: float, full_well_e: float, rmax: float
) -> float:
    """Place ``amount`` [e⁻] around one region in ``q`` (in place); return what found no room."""
    from scipy import ndimage  # noqa: PLC0415

    h, w = q.shape
    guess = math.sqrt(amount / full_well_e / math.pi) + 2.0
    pad = int(math.ceil(min(guess, rmax + 1.0)))
    while True:
        r0, r1 = max(bbox[0].start - pad, 0), min(bbox[0].stop + pad, h)
        c0, c1 = max(bbox[1].start - pad, 0), min(bbox[1].stop + pad, w)
        reg = region[r0:r1, c0:c1]
        dist = ndimage.distance_transform_edt(~reg)
        room = np.maximum(full_well_e - q[r0:r1, c0:c1], 0.0)
        ok = (dist > 0) & (dist <= rmax) & (room > 0)
        whole = r0 == 0 and c0 == 0 and r1 == h and c1 == w
        if room[ok].sum() >= amount or whole or pad >= rmax + 1.0:
            break
        pad *= 2
    give = _fill_rings(np.zeros(int(ok.sum()), dtype=np.intp), dist[ok], room[ok], np.array([amount]))
    q[r0:r1, c0:c1][ok] += give
    return max(amount - float(give.sum()), 0.0)


def bloom_radial(
    excess_e: np.ndarray, charge_e: np.ndarray, full_well_e: float, max_radius_px: float | None = None
) -> tuple[np.ndarray, float]:
    """Spill excess charge into the nearest pixels with room, ring by ring.

    Each 8-connected region of pixels with excess charge gives its total
    excess to the pixels around it in order of Euclidean distance from the
    region: every ring (pixels at equal distance) is filled to full well
    before the next one; the last ring is filled by the same fraction of
    each pixel's room, so the blob stays symmetric. Charge with no room
    within ``max_radius_px`` (or on the whole sensor) is returned as not
    placed.

    Implementation: one vectorised pass over a Euclidean distance transform
    fills, for every region at once, the pixels nearer to it than to any
    other region (its Voronoi cell). That result is kept for regions whose
    blob stays clear of their cell boundary, where it equals the isolated
    fill; the other regions (a sun next to bright cloud edges) are redone one
    after another, largest first, each filling rings around itself on the
    charge left by the others, so a big blob swallows a small neighbour.

    Parameters
    ----------
    excess_e : ndarray of shape (H, W)
        Charge to spill per pixel [e⁻] (>= 0).
    charge_e : ndarray of shape (H, W)
        Charge held, each <= full well [e⁻].
    full_well_e : float
        Full-well capacity [e⁻].
    max_radius_px : float or None
        Largest distance from the region that receives charge [px].

    Returns
    -------
    charge_e : ndarray of shape (H, W)
        Charge after spilling [e⁻].
    unplaced_e : float
        Charge for which there was no room [e⁻].
    """
    from scipy import ndimage  # noqa: PLC0415

    q = np.array(charge_e, dtype=np.float64, copy=True)
    ex = np.asarray(excess_e, dtype=np.float64)
    eight = np.ones((3, 3), dtype=bool)
    groups, n = ndimage.label(ex > 0, structure=eight)
    if n == 0:
        return q, 0.0
    rmax = math.inf if max_radius_px is None else float(max_radius_px)
    amount = np.asarray(ndimage.sum_labels(ex, groups, index=np.arange(1, n + 1)), dtype=np.float64)
    unplaced = 0.0
    qf = q.reshape(-1)  # a view: q is a fresh C-contiguous copy
    for _ in range(_BLOOM_MAX_ROUNDS):
        src = groups > 0
        dist, (iy, ix) = ndimage.distance_transform_edt(~src, return_indices=True)
        owner = groups[iy, ix]  # 1..n: the nearest region (its Voronoi cell)
        room = np.maximum(full_well_e - q, 0.0)
        cand = (~src) & (dist <= rmax) & (room > 0)
        key = owner[cand] - 1
        dcand = dist[cand]
        give = _fill_rings(key, dcand, room[cand], amount)
        placed = np.bincount(key, weights=give, minlength=n)
        reach = np.zeros(n)
        np.maximum.at(reach, key[give > 0], dcand[give > 0])
        left = amount - placed > 1e-9 * np.maximum(amount, 1.0)
        reach[left] = rmax
        # distance from region k to its cell boundary; a fill that stays clear of it is the
        # isolated fill (the nearest pixel of another cell is at most one step further out)
        edge = np.zeros(owner.shape, dtype=bool)
        edge[:-1] |= owner[:-1] != owner[1:]
        edge[1:] |= owner[1:] != owner[:-1]
        edge[:, :-1] |= owner[:, :-1] != owner[:, 1:]
        edge[:, 1:] |= owner[:, 1:] != owner[:, :-1]
        inradius = np.full(n, np.inf)
        if edge.any():
            np.minimum.at(inradius, owner[edge] - 1, dist[edge])
        accept = reach < inradius - 1.0
        acc_pix = accept[key]
        qf[np.flatnonzero(cand.ravel())[acc_pix]] += give[acc_pix]
        unplaced += float(np.clip(amount[accept] - placed[accept], 0.0, None).sum())
        if accept.all():
            return np.minimum(q, full_well_e, out=q), unplaced
        # regions whose blobs would meet are merged into clusters that fill rings around their union
        conflicted = ~accept
        zone = conflicted[owner - 1] & (dist <= reach[owner - 1] + 2.0)
        merged, m = ndimage.label(zone, structure=eight)
        in_conflict = src & conflicted[np.maximum(groups, 1) - 1]
        new_groups = np.where(in_conflict, merged, 0)
        rep = np.zeros(n + 1, dtype=np.intp)  # old region -> merged cluster (regions are connected)
        rep[groups[in_conflict]] = merged[in_conflict]
        old_ids = np.flatnonzero(conflicted) + 1
        new_amount = np.zeros(m + 1)
        np.add.at(new_amount, rep[old_ids], amount[old_ids - 1])
        if not accept.any() and m == conflicted.sum():
            break  # nothing settled and nothing merged: finish region by region
        keep = np.unique(new_groups[new_groups > 0])
        relabel = np.zeros(m + 1, dtype=np.intp)
        relabel[keep] = np.arange(1, keep.size + 1)
        groups = relabel[new_groups]
        amount = new_amount[keep]
        n = keep.size
    # the rest, one cluster after another, largest first, each on the charge left by the others
    slices = ndimage.find_objects(groups)
    for idx in np.argsort(-amount, kind="stable"):
        if slices[idx] is not None and amount[idx] > 0:
            unplaced += _bloom_region(q, groups == idx + 1, slices[idx], float(amount[idx]), full_well_e, rmax)
    np.minimum(q, full_well_e, out=q)  # guard against round-off above full well
    return q, unplaced


def clip_and_bloom(charge_e: np.ndarray, settings: ResponseSettings) -> tuple[np.ndarray, dict]:
    """Clip collected charge at full well and spread the excess (step 4).

    Parameters
    ----------
    charge_e : ndarray of shape (H, W, 3)
        Collected charge [e⁻].
    settings : ResponseSettings
        ``full_well_e``, ``bloom``, ``bloom_spill_fraction``, ``bloom_max_radius_px``.

    Returns
    -------
    charge_e : ndarray of shape (H, W, 3)
        Charge held by each pixel, in [0, full_well_e] [e⁻].
    info : dict
        ``charge_total_e`` (input), ``excess_e``, ``spilled_e``, ``drained_e``
        (anti-blooming drain plus charge with no room), ``lost_edge_e`` (run off
        the sensor edge), ``saturated_fraction_before_bloom`` (pixel-channels
        above full well) [-]. ``charge_total_e = Σ out + drained_e + lost_edge_e``.
    """
    fw = settings.full_well_e
    q = np.asarray(charge_e, dtype=np.float64)
    excess = np.maximum(q - fw, 0.0)
    held = np.minimum(q, fw)
    total_excess = float(excess.sum())
    info: dict[str, Any] = {
        "charge_total_e": float(q.sum()),
        "excess_e": total_excess,
        "saturated_fraction_before_bloom": float(np.mean(q > fw)) if q.size else 0.0,
        "bloom": settings.bloom,
    }
    spill = excess * settings.bloom_spill_fraction if settings.bloom != "none" else np.zeros_like(excess)
    drained = total_excess - float(spill.sum())
    lost_edge = 0.0
    if settings.bloom != "none" and float(spill.sum()) > 0.0:
        out = np.empty_like(held)
        for c in range(held.shape[-1]):
            if settings.bloom == "column":
                out[..., c], lost = bloom_column(spill[..., c], held[..., c], fw)
                lost_edge += lost
            else:
                out[..., c], unplaced = bloom_radial(spill[..., c], held[..., c], fw, settings.bloom_max_radius_px)
                drained += unplaced
        held = out
    info.update(spilled_e=float(spill.sum()), drained_e=drained, lost_edge_e=lost_edge)
    return held, info


def digitize(charge_e: np.ndarray, settings: ResponseSettings) -> np.ndarray:
    """ADC: ``clip(round(charge / gain), 0, 2^adc_bits − 1)`` [DN] as float64 integers (step 6)."""
    dn = np.floor(np.asarray(charge_e, dtype=np.float64) / settings.gain + 0.5)
    return np.clip(dn, 0.0, float(settings.dn_max))


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """sRGB OETF (IEC 61966-2-1): linear [0, 1] -> encoded [0, 1] [-]."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """Inverse sRGB OETF (IEC 61966-2-1): encoded [0, 1] -> linear [0, 1] [-]."""
    y = np.clip(np.asarray(encoded, dtype=np.float64), 0.0, 1.0)
    return np.where(y <= 0.04045, y / 12.92, np.power((y + 0.055) / 1.055, 2.4))


def quantize_8bit(values: np.ndarray) -> np.ndarray:
    """[0, 1] floats -> uint8 by ``floor(255 v + 0.5)`` (round half up), clipped [DN]."""
    v = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64), nan=0.0), 0.0, 1.0)
    return np.floor(v * 255.0 + 0.5).astype(np.uint8)


def _check_inputs(radiance: np.ndarray, valid_mask: np.ndarray | None, lens: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate radiance and the image-circle mask; return float64 radiance (0 outside) and mask."""
    rad = np.asarray(radiance)
    if rad.ndim != 3 or rad.shape[2] != 3:
        raise ImageShapeError(f"radiance must have shape (H, W, 3), got {rad.shape}")
    if not np.issubdtype(rad.dtype, np.floating):
        raise ImageShapeError(f"radiance must be a linear float array, got dtype {rad.dtype}")
    h, w = rad.shape[:2]
    if valid_mask is None:
        mask = _lens_geometry(lens, (h, w))[2] if lens is not None else np.ones((h, w), dtype=bool)
    else:
        mask = np.asarray(valid_mask)
        if mask.shape != (h, w):
            raise ImageShapeError(f"valid_mask must have shape {(h, w)}, got {mask.shape}")
        mask = mask.astype(bool)
    rad = np.where(mask[..., None], rad.astype(np.float64), 0.0)
    bad = ~np.isfinite(rad)
    if bad.any():
        r, c = np.argwhere(bad.any(axis=-1))[0]
        raise InputError(
            f"radiance has {int(bad.sum())} non-finite values inside the image circle (first at row {r}, column {c})"
        )
    return rad, mask


def apply_response(
    radiance: np.ndarray,
    settings: ResponseSettings | dict | None = None,
    seed: int | None = None,
    valid_mask: np.ndarray | None = None,
    *,
    lens: Any = None,
    zenith_rad: np.ndarray | None = None,
    exposure_offset_ev: float = 0.0,
) -> tuple[np.ndarray, dict]:
    """Turn linear radiance into the camera's 8-bit sRGB image.

    Parameters
    ----------
    radiance : ndarray of shape (H, W, 3), float
        Linear RGB radiance from the renderer [radiance unit, e.g.
        W m^-2 sr^-1 per channel]; NaN allowed only outside the image circle.
        Negative values are treated as 0.
    settings : ResponseSettings or dict or None
        Response settings (a dict is validated; None: defaults).
    seed : int or None
        Extra noise seed combined with ``settings.noise_seed`` (e.g. frame or
        station index) [-].
    valid_mask : ndarray of bool, shape (H, W), optional
        Image circle; pixels outside it are exactly 0 and are not metered.
        Default: from ``lens`` if given, else every pixel.
    lens : allsky_core.Lens or Camera, optional
        For the vignetting geometry and the default image circle.
    zenith_rad : ndarray of shape (H, W), optional
        Angle from the optical axis [rad], for ``vignetting="cos4"`` without a lens.
    exposure_offset_ev : float
        This image's exposure relative to the metered (or fixed) one [stops]: a bracket member.

    Returns
    -------
    image : ndarray of shape (H, W, 3), uint8
        sRGB-encoded (or linear, with ``srgb=False``) image [DN].
    info : dict
        Plain-JSON diagnostics: ``exposure_mode``, ``exposure_ev`` [stops],
        ``exposure_scale_e_per_unit`` [e⁻/unit], auto-exposure values,
        ``gain_e_per_dn``, ``white_dn``, ``noise_entropy``, charge bookkeeping
        of :func:`clip_and_bloom` [e⁻], ``saturated_fraction`` (valid
        pixel-channels at full well after bloom) [-],
        ``saturated_pixel_fraction`` (valid pixels with any channel at full
        well) [-], ``clipped_fraction`` (valid pixel-channels at 255) [-],
        ``valid_fraction`` [-] and ``mean_signal_e`` [e⁻].

    Raises
    ------
    ImageShapeError
        ``radiance`` or ``valid_mask`` has the wrong shape or dtype.
    InputError
        Non-finite radiance inside the image circle; bad seed.
    ResponseSettingsError
        ``settings`` given as an invalid dict.
    """
    if settings is None or isinstance(settings, dict):
        settings = ResponseSettings.from_dict(settings)
    elif not isinstance(settings, ResponseSettings):
        raise InputError(f"settings must be ResponseSettings, a dict or None, got {type(settings).__name__}")
    rng = noise_rng(settings, seed)
    rad, mask = _check_inputs(radiance, valid_mask, lens)
    negative = int(np.count_nonzero(rad < 0.0))
    rad = np.maximum(rad, 0.0)

    # 1-2. vignetting and exposure -> expected photo-electrons [e-]
    vig = vignetting_factor(settings, rad.shape[:2], lens=lens, zenith_rad=zenith_rad, valid_mask=mask)
    vig = vig * housing_factor(settings, rad.shape[:2], lens=lens, valid_mask=mask)
    irr = rad * vig[..., None]
    k, info = exposure_scale(irr, settings, mask)
    if exposure_offset_ev:
        k *= 2.0 ** float(exposure_offset_ev)
        info.update(exposure_ev=info["exposure_ev"] + float(exposure_offset_ev), exposure_scale_e_per_unit=k)
    info["exposure_offset_ev"] = float(exposure_offset_ev)
    if settings.exposure_time_s is not None:
        info["exposure_time_s"] = float(settings.exposure_time_s) * 2.0 ** float(exposure_offset_ev)
    mu = irr * k
    # 3. shot noise [e-]
    charge = add_shot_noise(mu, rng) if settings.noise else mu
    # 4. full well and bloom [e-]
    charge, bloom_info = clip_and_bloom(charge, settings)
    info.update(bloom_info)
    fw = settings.full_well_e
    at_fw = charge >= fw * (1.0 - 1e-12)
    # 5. read noise [e-]
    signal = add_read_noise(charge, settings.read_noise_e, rng) if settings.noise else charge
    # 6-7. ADC [DN] and normalisation [-]
    dn = digitize(signal, settings)
    linear = np.minimum(dn / settings.white_dn, 1.0)
    # 7b. white balance and colour matrix [-]
    linear = colour_transform(linear, settings)
    # 8-9. OETF and 8-bit [DN]
    encoded = srgb_encode(linear) if settings.srgb else linear
    image = quantize_8bit(encoded)
    image[~mask] = 0

    n_valid = int(mask.sum())
    info.update(
        gain_e_per_dn=settings.gain,
        white_dn=settings.white_dn,
        full_well_e=fw,
        noise=settings.noise,
        noise_entropy=[int(settings.noise_seed)] + ([int(seed)] if seed is not None else []),
        negative_radiance_count=negative,
        valid_fraction=n_valid / mask.size,
        saturated_fraction=float(at_fw[mask].mean()) if n_valid else 0.0,
        saturated_pixel_fraction=float(at_fw.any(axis=-1)[mask].mean()) if n_valid else 0.0,
        clipped_fraction=float((image[mask] == 255).mean()) if n_valid else 0.0,
        mean_signal_e=float(charge[mask].mean()) if n_valid else 0.0,
        srgb=settings.srgb,
    )
    return image, info


def invert_response(image: np.ndarray, info: dict, srgb: bool = True) -> np.ndarray:
    """Approximate linear radiance from an 8-bit image and its ``info`` [radiance unit].

    Undoes steps 9-6 and the exposure (not vignetting, the housing, the colour transform of step
    7b, noise or saturation):
    ``L ≈ decode(image / 255) · white_dn · gain / k``. Saturated pixels give
    the full-well radiance, a lower bound.

    Parameters
    ----------
    image : ndarray of shape (H, W, 3), uint8
        Output of :func:`apply_response` [DN].
    info : dict
        Its ``info`` (``white_dn``, ``gain_e_per_dn``, ``exposure_scale_e_per_unit``).
    srgb : bool
        Whether the image is sRGB-encoded.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ImageShapeError(f"image must be uint8, got dtype {img.dtype}")
    v = img.astype(np.float64) / 255.0
    linear = srgb_decode(v) if srgb else v
    return linear * info["white_dn"] * info["gain_e_per_dn"] / info["exposure_scale_e_per_unit"]
