"""Fisheye (all-sky) sensor plugin for Mitsuba 3, and the sensor dict of a camera.

The plugin ``"allsky_fisheye"`` is a thin adapter over the projection formulas of
:mod:`allsky_core.lens` (``docs/conventions.md``, table "Lens"): for every film
sample it computes the pixel coordinate, inverts the radial mapping r = g(θ)
and emits a ray from the pinhole along that direction. It supports every
projection of :data:`allsky_core.lens.PROJECTIONS` (equidistant, equisolid,
orthographic, stereographic, rectilinear and the Kannala-Brandt polynomial,
inverted by safeguarded Newton iterations in Dr.Jit; Kannala & Brandt 2006,
doi:10.1109/TPAMI.2006.153).

Plugin properties
-----------------
``projection`` (str, default ``"equidistant"``), ``f_px`` (focal length [px],
required), ``cx``, ``cy`` (principal point [px], default the image centre),
``fov_deg`` (full field of view [deg], default 180), ``k1`` .. ``k4``
(Kannala-Brandt coefficients, ``polynomial`` only [-]), ``to_world``
(camera-to-world rotation + translation), ``differentials`` (bool, default
true: ray differentials towards the pixels (u + 1, v) and (u, v + 1)), plus
the usual ``film`` and ``sampler``. Bad values raise
:class:`SensorPropertyError` (Mitsuba's loader re-raises it as a
``RuntimeError`` carrying the same message).

Frames and image orientation
----------------------------
* Mitsuba's world frame is the scene's ENU frame: x east, y north, z up [m].
* The camera frame is that of ``docs/conventions.md``: ``z_cam`` is the optical
  axis, ``x_cam`` points along +u (image right), ``y_cam`` along +v (image down).
  ``to_world`` is the camera-to-world transform whose rotation has the columns
  ``x_cam, y_cam, z_cam`` (in ENU) and whose translation is the pinhole position.
* Pixel coordinates put the centre of the top-left pixel at (0, 0): a film
  position sample ``p`` in [0, 1]^2 (relative to the film, no crop window) is
  the pixel coordinate ``u = p.x W - 0.5``, ``v = p.y H - 0.5``.
* With the default mount (heading 0, no tilt) the camera looks up with
  **north at the image top and east at the image left** (so +u is west and
  +v is south), exactly as :class:`allsky_core.camera.Mount` defines it.
  Note that this is the mirror image of a map with north up.

Film samples whose direction lies beyond ``fov_deg / 2`` from the axis (outside
the image circle) get a zero weight and a ray of zero length: they are black in
radiance and empty in every AOV (``aov`` integrator: depth 0, position 0, shape
index 0), never wrapped around.

This is not a :class:`mitsuba.Sensor` subclass at import time: Mitsuba classes
belong to the variant active when they are defined, so :func:`register` defines
and registers the class after ``mi.set_variant`` (it is called by
:func:`synth.backend.init_mitsuba`).
"""

from __future__ import annotations

import math

import numpy as np

from allsky_core.errors import InputError
from allsky_core.lens import _MAX_HALF_FOV_RAD, PROJECTIONS, Lens, radius_from_theta
from synth import backend

#: Name under which the plugin is registered.
PLUGIN_NAME = "allsky_fisheye"

#: Most Newton iterations used to invert the polynomial (Kannala-Brandt) mapping.
MAX_NEWTON_ITERATIONS = 30
#: Convergence goal of the Newton iteration, as an image radius [px].
NEWTON_TOL_PX = 1e-4


class SensorPropertyError(InputError):
    """A property of the ``allsky_fisheye`` sensor is missing or out of range."""


# Variants for which the plugin class is registered -> the class.
_REGISTERED: dict[str, type] = {}


def _check_properties(projection, f_px, fov_deg, k) -> float:
    """Validate the lens properties; returns the image-circle radius [px]."""
    if projection not in PROJECTIONS:
        raise SensorPropertyError(
            f"allsky_fisheye: projection: unknown projection {projection!r}; expected one of {PROJECTIONS}"
        )
    if not (math.isfinite(f_px) and f_px > 0):
        raise SensorPropertyError(f"allsky_fisheye: f_px: expected a positive focal length [px], got {f_px!r}")
    half = math.radians(fov_deg) / 2.0 if math.isfinite(fov_deg) else float("nan")
    limit = _MAX_HALF_FOV_RAD[projection]
    if not (0.0 < half <= limit + 1e-12):
        raise SensorPropertyError(
            f"allsky_fisheye: fov_deg: {fov_deg!r} is out of range for {projection} "
            f"(expected 0 < fov_deg <= {math.degrees(2 * limit):.1f})"
        )
    if projection == "polynomial":
        t = np.linspace(0.0, half, 1024)
        d = 1.0 + sum((2 * i + 3) * ki * t ** (2 * i + 2) for i, ki in enumerate(k))
        if np.any(d <= 0):
            raise SensorPropertyError(
                f"allsky_fisheye: k1..k4: polynomial {tuple(k)} is not monotonic up to {fov_deg / 2:g} deg"
            )
    return float(radius_from_theta(projection, min(half, limit), f_px, k))


def _newton_step(t, x, k, theta_max):
    """One safeguarded Newton step for θ + k1 θ³ + k2 θ⁵ + k3 θ⁷ + k4 θ⁹ = x (numpy or Dr.Jit)."""
    k1, k2, k3, k4 = k
    t2 = t * t
    g = t * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - x
    dg = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
    t = t - g / dg
    # Valid pixels have their root in [0, θ_max]; clamping keeps the iteration there.
    return np.minimum(np.maximum(t, 0.0), theta_max) if isinstance(t, np.ndarray) else t


def newton_iterations(f_px: float, fov_deg: float, k) -> int:
    """Newton iterations that invert a polynomial lens to ``NEWTON_TOL_PX`` everywhere in its circle.

    Runs the same iteration as the sensor (start θ = r/f, clamped to [0, θ_max])
    in float64 on a fine grid of radii and returns the count needed [-].

    Raises
    ------
    SensorPropertyError
        When it does not converge within ``MAX_NEWTON_ITERATIONS``.
    """
    k = tuple(k) + (0.0,) * (4 - len(k))
    half = math.radians(fov_deg) / 2.0
    x = radius_from_theta("polynomial", np.linspace(0.0, half, 4097), 1.0, k)
    t = x.copy()
    for n in range(1, MAX_NEWTON_ITERATIONS + 1):
        t = _newton_step(t, x, k, half)
        err = np.abs(radius_from_theta("polynomial", t, f_px, k) - f_px * x)
        if err.max() < NEWTON_TOL_PX:
            return n + 1  # one more for float32 rounding of the start value
    raise SensorPropertyError(
        f"allsky_fisheye: k1..k4: Newton inversion of the polynomial {k} does not converge "
        f"within {MAX_NEWTON_ITERATIONS} iterations (residual {err.max():.3g} px)"
    )


def _check_to_world(m) -> None:
    """``to_world`` must be a rotation (orthonormal, right-handed) plus a translation."""
    r = np.asarray(m, dtype=float)[:3, :3]
    if not (np.allclose(r.T @ r, np.eye(3), atol=1e-4) and np.linalg.det(r) > 0):
        raise SensorPropertyError(
            "allsky_fisheye: to_world: expected a rotation and a translation "
            f"(orthonormal, right-handed 3x3 part), got {np.round(r, 6).tolist()}"
        )


def _define_class(mi, dr):
    """Define the sensor class for the active variant."""

    class AllskyFisheyeSensor(mi.Sensor):
        """Pinhole fisheye sensor; see the module docstring of :mod:`synth.sensor`."""

        def __init__(self, props):
            mi.Sensor.__init__(self, props)
            projection = str(props.get("projection", "equidistant"))
            f_px = float(props.get("f_px", float("nan")))
            fov_deg = float(props.get("fov_deg", 180.0))
            size = self.film().size()
            cx = float(props.get("cx", (size[0] - 1) / 2.0))
            cy = float(props.get("cy", (size[1] - 1) / 2.0))
            k = [float(props.get(f"k{i}", 0.0)) for i in range(1, 5)]
            if projection != "polynomial" and any(k):
                raise SensorPropertyError(
                    f"allsky_fisheye: k1..k4: coefficients are only used by 'polynomial', not {projection!r}"
                )
            if not (math.isfinite(cx) and math.isfinite(cy)):
                raise SensorPropertyError(f"allsky_fisheye: cx, cy: expected finite pixels, got {(cx, cy)!r}")
            self.m_r_max = _check_properties(projection, f_px, fov_deg, k)
            self.m_projection = projection
            self.m_f_px = f_px
            self.m_cx, self.m_cy = cx, cy
            self.m_fov_deg = fov_deg
            self.m_k = k
            self.m_newton = newton_iterations(f_px, fov_deg, k) if projection == "polynomial" else 0
            self.m_theta_max = math.radians(fov_deg) / 2.0
            _check_to_world(np.array(self.m_to_world.matrix).reshape(4, 4))
            self.m_spectral = bool(mi.is_spectral)
            self.m_differentials = bool(props.get("differentials", True))
            self.m_needs_sample_3 = False
            self._update()

        # -- helpers --------------------------------------------------------------
        def _update(self):
            film = self.film()
            crop = film.crop_size()
            off = film.crop_offset()
            # Pixel coordinate (u, v) = sample * crop_size + crop_offset - 0.5, minus (cx, cy).
            self.m_scale = (float(crop[0]), float(crop[1]))
            self.m_offset = (float(off[0]) - 0.5 - self.m_cx, float(off[1]) - 0.5 - self.m_cy)
            self.m_inv_f = 1.0 / self.m_f_px
            self.m_r_max2 = self.m_r_max * self.m_r_max * (1.0 + 1e-6)

        def _direction(self, du, dv):
            """Camera-frame unit direction and validity for offsets from the principal point [px]."""
            inv_f = self.m_inv_f
            p = self.m_projection
            r2 = dr.fma(du, du, dv * dv)
            valid = r2 <= self.m_r_max2
            if p == "rectilinear":
                d = dr.normalize(mi.Vector3f(du * inv_f, dv * inv_f, 1.0))
                return d, valid
            r = dr.sqrt(r2)
            x = r * inv_f  # r / f
            if p == "equidistant":
                s, c = dr.sincos(x)
                s_over_r = dr.select(x > 1e-4, s / r, inv_f * (1.0 - x * x / 6.0))
            elif p == "equisolid":
                # θ = 2 asin(x/2): sin θ = x sqrt(1 - x²/4), cos θ = 1 - x²/2.
                h = dr.minimum(x * x * 0.25, 1.0)
                s_over_r = inv_f * dr.sqrt(1.0 - h)
                c = 1.0 - 2.0 * h
            elif p == "orthographic":
                s_over_r = dr.full(mi.Float, inv_f, dr.width(du))
                c = dr.sqrt(dr.maximum((1.0 - x) * (1.0 + x), 0.0))
            elif p == "stereographic":
                # t = tan(θ/2) = x/2: sin θ = 2t/(1+t²), cos θ = (1-t²)/(1+t²).
                t2 = x * x * 0.25
                inv = dr.rcp(1.0 + t2)
                s_over_r = inv_f * inv
                c = (1.0 - t2) * inv
            elif p == "polynomial":
                t = mi.Float(x)
                for _ in range(self.m_newton):
                    t = dr.clip(_newton_step(t, x, self.m_k, self.m_theta_max), 0.0, self.m_theta_max)
                s, c = dr.sincos(t)
                s_over_r = dr.select(x > 1e-4, s / r, inv_f * (1.0 - x * x / 6.0))
            else:  # pragma: no cover (validated in __init__)
                raise SensorPropertyError(f"allsky_fisheye: projection {p!r}")
            d = mi.Vector3f(du * s_over_r, dv * s_over_r, c)
            # Outside the circle: a unit vector along the axis (the ray has zero length anyway).
            d = dr.select(valid, d, mi.Vector3f(0.0, 0.0, 1.0))
            return d, valid

        def _camera_ray(self, sample2):
            du = dr.fma(sample2.x, self.m_scale[0], self.m_offset[0])
            dv = dr.fma(sample2.y, self.m_scale[1], self.m_offset[1])
            return du, dv

        def _sample(self, ray, time, sample1, sample2, active, differentials):
            du, dv = self._camera_ray(sample2)
            d, valid = self._direction(du, dv)
            to_world = self.m_to_world
            o = to_world @ mi.Point3f(0.0, 0.0, 0.0)
            ray.time = time
            ray.o = o
            ray.d = to_world @ d
            ray.maxt = dr.select(valid, dr.largest(mi.Float), 0.0)  # zero length outside the circle
            mask = mi.Float(dr.select(valid & active, 1.0, 0.0))
            if self.m_spectral:
                wavelengths, wav_weight = self.sample_wavelengths(
                    dr.zeros(mi.SurfaceInteraction3f), sample1, active
                )
                ray.wavelengths = wavelengths
                weight = wav_weight * mask
            else:
                weight = mi.Spectrum(mask)
            if differentials:
                # Neighbouring pixels (u + 1, v) and (u, v + 1).
                dx, _ = self._direction(du + 1.0, dv)
                dy, _ = self._direction(du, dv + 1.0)
                ray.o_x = o
                ray.o_y = o
                ray.d_x = to_world @ dx
                ray.d_y = to_world @ dy
                ray.has_differentials = True
            return ray, weight

        # -- Sensor interface -----------------------------------------------------
        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            return self._sample(mi.Ray3f(), time, sample1, sample2, active, False)

        def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
            return self._sample(mi.RayDifferential3f(), time, sample1, sample2, active, self.m_differentials)

        def bbox(self):
            p = self.m_to_world @ mi.ScalarPoint3f(0.0, 0.0, 0.0)
            return mi.ScalarBoundingBox3f(p, p)

        def traverse(self, callback):
            mi.Sensor.traverse(self, callback)
            callback.put("to_world", self.m_to_world, mi.ParamFlags.NonDifferentiable)

        def parameters_changed(self, keys):
            mi.Sensor.parameters_changed(self, keys)
            self._update()

        def to_string(self):
            k = f", k={self.m_k}" if self.m_projection == "polynomial" else ""
            return (
                f"AllskyFisheyeSensor[projection={self.m_projection}, f_px={self.m_f_px:g}, "
                f"cx={self.m_cx:g}, cy={self.m_cy:g}, fov_deg={self.m_fov_deg:g}{k}, "
                f"film={self.film().size()}, to_world={self.m_to_world}]"
            )

    return AllskyFisheyeSensor


def register():
    """Register the ``allsky_fisheye`` sensor for the active Mitsuba variant.

    Call after ``mi.set_variant``; ``synth.backend.init_mitsuba`` does, as this module adds it with ``backend.add_plugin``. Calling it
    again for the same variant does nothing.

    Returns
    -------
    type
        The sensor class of the active variant.
    """
    import drjit as dr  # noqa: PLC0415 (after the backend is chosen)
    import mitsuba as mi  # noqa: PLC0415

    variant = mi.variant()
    if variant is None:
        raise InputError("synth.sensor.register: no Mitsuba variant is set; call synth.backend.init_mitsuba()")
    cls = _REGISTERED.get(variant)
    if cls is None:
        cls = _define_class(mi, dr)
        mi.register_sensor(PLUGIN_NAME, lambda props: cls(props))
        _REGISTERED[variant] = cls
    return cls


def _scaled_lens(lens: Lens, width: int | None, height: int | None) -> Lens:
    """The lens rendered at another (uniformly scaled) image size."""
    w = lens.width if width is None else int(width)
    h = lens.height if height is None else int(height)
    if w <= 0 or h <= 0:
        raise InputError(f"width, height: expected positive image sizes [px], got {(width, height)!r}")
    if (w, h) == (lens.width, lens.height):
        return lens
    sx, sy = w / lens.width, h / lens.height
    # Uniform scale (up to rounding the height to whole pixels): square pixels stay square.
    if round(lens.height * sx) != h:
        raise InputError(
            f"width, height: {w}x{h} does not scale the lens image {lens.width}x{lens.height} uniformly"
        )
    return lens.replace(
        f_px=lens.f_px * sx,
        cx=(lens.cx + 0.5) * sx - 0.5,
        cy=(lens.cy + 0.5) * sy - 0.5,
        width=w,
        height=h,
    )


def to_world_matrix(camera, position_enu_m) -> np.ndarray:
    """Camera-to-world 4x4 matrix: ``translate(position) @ mount.rotation``.

    Parameters
    ----------
    camera : allsky_core.Camera
        Lens and mount.
    position_enu_m : array_like of shape (3,)
        Pinhole position in the scene ENU frame [m].

    Returns
    -------
    ndarray of shape (4, 4)
        Columns ``x_cam, y_cam, z_cam`` (ENU) and the position [-, m].
    """
    p = np.asarray(position_enu_m, dtype=float).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InputError(f"position_enu_m: expected 3 finite ENU coordinates [m], got {position_enu_m!r}")
    m = np.eye(4)
    m[:3, :3] = camera.mount.rotation
    m[:3, 3] = p
    return m


def sensor_dict(
    camera,
    position_enu_m,
    width: int | None = None,
    height: int | None = None,
    spp: int = 16,
    sampler: str = "independent",
    seed: int = 0,
    film_extra: dict | None = None,
) -> dict:
    """Mitsuba sensor dict of an ``allsky_fisheye`` sensor for a mounted camera.

    Parameters
    ----------
    camera : allsky_core.Camera or allsky_core.calibration.Calibration
        Lens (projection, f, principal point, fov, image size) and mount.
    position_enu_m : array_like of shape (3,)
        Pinhole position in the scene ENU frame [m].
    width, height : int, optional
        Image size [px]; the lens's by default. Another size scales the lens
        uniformly (f, and the principal point about the image corner).
    spp : int
        Samples per pixel [-].
    sampler : str
        Mitsuba sampler plugin (``independent``, ``stratified``, ``multijitter``...).
    seed : int
        Sampler seed [-].
    film_extra : dict, optional
        Extra entries for the ``hdrfilm`` dict (e.g. ``{"pixel_format": "rgba"}``).

    Returns
    -------
    dict
        For ``mi.load_dict`` or as the ``sensor`` entry of a scene dict (needs
        :func:`register`, i.e. ``init_mitsuba()``, before loading).
    """
    camera = getattr(camera, "camera", camera)  # a Calibration carries its Camera
    lens = _scaled_lens(camera.lens, width, height)
    if not (isinstance(spp, (int, np.integer)) and spp > 0):
        raise InputError(f"spp: expected a positive integer number of samples per pixel, got {spp!r}")
    mi = backend.init_mitsuba()

    film = {
        "type": "hdrfilm",
        "width": int(lens.width),
        "height": int(lens.height),
        "pixel_format": "rgb",
        "rfilter": {"type": "box"},
    }
    if film_extra:
        film.update(film_extra)
    d = {
        "type": PLUGIN_NAME,
        "projection": lens.projection,
        "f_px": float(lens.f_px),
        "cx": float(lens.cx),
        "cy": float(lens.cy),
        "fov_deg": float(lens.fov_deg),
        "to_world": mi.ScalarTransform4f(to_world_matrix(camera, position_enu_m).tolist()),
        "film": film,
        "sampler": {"type": sampler, "sample_count": int(spp), "seed": int(seed)},
    }
    for i, ki in enumerate(lens.k):
        d[f"k{i + 1}"] = float(ki)
    return d


backend.add_plugin(register)
