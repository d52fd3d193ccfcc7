"""The calibration result: a frozen, JSON-serialisable :class:`Calibration`."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import tempfile

import numpy as np

from allsky_core.camera import Camera
from allsky_core.errors import InputError

FORMAT = "allsky-calibration/1"


def _frozen_array(a, shape_tail=None):
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


@dataclasses.dataclass(frozen=True, eq=False)
class Calibration:
    """A calibrated camera with the precision of its parameters.

    Attributes
    ----------
    camera : Camera
        Lens (principal point, scale ``f_px``, projection, fov) and mount (heading, tilt).
    method : str
        How it was obtained: ``"grid"``, ``"sun_track"``, ``"auto"``, ``"thesis"``, ...
    parameter_names : tuple of str
        Names of the estimated parameters (units in the names: px, -, deg).
    parameters : ndarray of shape (u,)
        Their values.
    covariance : ndarray of shape (u, u)
        Their covariance, ``sigma0^2 N^-1`` for least-squares fits, in the
        parameters' units squared; NaN where not estimated.
    residuals_px : ndarray of shape (N, 2)
        Observed minus computed pixels of the calibration points [px] (N may be 0).
    sigma0_px : float
        A-posteriori standard deviation of unit weight [px]; NaN if not applicable.
    rmse_px : float
        Reprojection RMSE of the inliers (2-D residual lengths) [px]; NaN if not applicable.
    diagnostics : dict
        JSON-serialisable extra information (candidate scores, point counts, circle fits).
    """

    camera: Camera
    method: str
    parameter_names: tuple = ()
    parameters: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    covariance: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 0)))
    residuals_px: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    sigma0_px: float = float("nan")
    rmse_px: float = float("nan")
    diagnostics: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.camera, Camera):
            raise InputError(f"camera: expected an allsky_core.Camera, got {type(self.camera).__name__}")
        names = tuple(str(n) for n in self.parameter_names)
        object.__setattr__(self, "parameter_names", names)
        p = _frozen_array(self.parameters).reshape(-1)
        c = _frozen_array(self.covariance).reshape(len(p), len(p)) if len(p) else _frozen_array(np.zeros((0, 0)))
        r = _frozen_array(self.residuals_px).reshape(-1, 2)
        if len(p) != len(names):
            raise InputError(f"parameters: {len(p)} values for {len(names)} parameter_names")
        object.__setattr__(self, "parameters", p)
        object.__setattr__(self, "covariance", c)
        object.__setattr__(self, "residuals_px", r)
        object.__setattr__(self, "sigma0_px", float(self.sigma0_px))
        object.__setattr__(self, "rmse_px", float(self.rmse_px))
        object.__setattr__(self, "diagnostics", _jsonable(dict(self.diagnostics)))

    # -- access -------------------------------------------------------------------
    @property
    def values(self) -> dict:
        """Parameter values by name."""
        return {n: float(v) for n, v in zip(self.parameter_names, self.parameters)}

    @property
    def standard_errors(self) -> dict:
        """Standard error of every parameter by name (NaN where unknown)."""
        d = np.diag(self.covariance) if len(self.parameters) else np.zeros(0)
        return {n: float(np.sqrt(v)) if v >= 0 else float("nan") for n, v in zip(self.parameter_names, d)}

    def sigma(self, name: str) -> float:
        """Standard error of one parameter (``"cx"``, ``"heading_deg"``, ...)."""
        if name not in self.parameter_names:
            raise InputError(f"name: {name!r} is not a calibrated parameter; have {list(self.parameter_names)}")
        return self.standard_errors[name]

    def covariance_of(self, names) -> np.ndarray:
        """Sub-matrix of the covariance for some parameter names."""
        idx = [self.parameter_names.index(n) for n in names]
        return np.array(self.covariance)[np.ix_(idx, idx)]

    @property
    def zenith_pixel(self) -> np.ndarray:
        """Pixel (u, v) the zenith direction projects to [px]."""
        pix, _ = self.camera.project(np.array([0.0, 0.0, 1.0]))
        return pix

    def pixel_zenith_sigma_deg(self, pixels_px) -> np.ndarray:
        """Standard error of the zenith angle the calibration gives at fixed pixels (N,) [deg].

        Full first-order propagation of the covariance (principal point, scale,
        coefficients, heading and tilt: a tilt error moves every pixel's zenith
        angle, a scale error the far ones most), by a numerical Jacobian of the
        unprojected pixel's zenith angle (seed 001: the law of propagation of
        variances). NaN where the covariance is not known.

        Parameters
        ----------
        pixels_px : array_like of shape (N, 2) or (2,)
            Pixels (u, v) [px].

        Raises
        ------
        InputError
            The parameters are not ``(cx, cy, f_px, [k...], heading_deg, tilt_east_deg, tilt_north_deg)``.
        """
        pix = np.asarray(pixels_px, float).reshape(-1, 2)

        def zen(cam):
            d, _ = cam.unproject(pix)
            return np.degrees(np.arccos(np.clip(d[:, 2], -1.0, 1.0)))

        G, Cu = self._propagation(zen, "the pixel zenith angle", angle_step=1e-5, zero=0.0)
        if Cu is None:
            return np.full(len(pix), np.nan)
        return np.sqrt(np.maximum(np.einsum("ni,ij,nj->n", G, Cu, G), 0.0))

    def zenith_pixel_covariance(self) -> np.ndarray:
        """Covariance of the pixel the zenith direction projects to, (2, 2) [px^2].

        The zenith pixel is where the camera model puts the direction (0, 0, 1): the principal point
        moved by the tilt (about ``f_px * tilt`` [rad] near the axis; 1 px at 128 px for a 1.2 deg
        tilt). Its covariance is the full first-order propagation of the calibration's covariance
        (principal point, scale, heading, tilt: ``G C G^T`` with ``G`` the numerical Jacobian of the
        projected zenith, seed 001's law of propagation of variances), not the principal point's
        alone. NaN where a parameter the zenith pixel depends on has no finite variance.

        Raises
        ------
        InputError
            The parameters are not ``(cx, cy, f_px, [k...], heading_deg, tilt_east_deg, tilt_north_deg)``.
        """
        up = np.array([[0.0, 0.0, 1.0]])
        # 1e-3 deg: the projection's rounding makes steps of 1e-5 deg 0.1 % off.
        G, Cu = self._propagation(lambda cam: cam.project(up)[0][0], "the zenith pixel", angle_step=1e-3, zero=1e-9)
        if Cu is None:
            return np.full((2, 2), np.nan)
        return G @ Cu @ G.T

    def _propagation(self, quantity, what: str, *, angle_step: float, zero: float):
        """Numerical Jacobian ``G`` of ``quantity(camera)`` over the parameters it depends on (|dq/dx| above
        ``zero``) and their covariance; ``(G, None)`` where one of those has no finite variance. Central
        differences: 1e-4 of the value (at least 1e-4) for ``cx, cy, f_px``, ``angle_step`` [deg] else."""
        from allsky_core.calibration.model import _camera_from_parameters, parameter_names  # noqa: PLC0415

        lens = self.camera.lens
        names = list(self.parameter_names)
        if names != parameter_names(lens.projection, len(lens.k)):
            raise InputError(f"parameter_names: {names} are not those of a {lens.projection} camera model; "
                             f"cannot propagate to {what}")
        x = np.asarray(self.parameters, float)

        def q(xx):
            return np.asarray(quantity(_camera_from_parameters(xx, lens.projection, lens.width, lens.height,
                                                               lens.fov_deg)), float).reshape(-1)

        G = None
        for i in range(len(x)):
            h = 1e-4 * max(1.0, abs(x[i])) if names[i] in ("cx", "cy", "f_px") else angle_step
            e = np.zeros(len(x))
            e[i] = h
            col = (q(x + e) - q(x - e)) / (2 * h)
            G = np.zeros((len(col), len(x))) if G is None else G
            G[:, i] = col
        used = np.any(np.abs(G) > zero, axis=0)
        Cu = np.array(self.covariance, float)[np.ix_(used, used)]
        return G[:, used], (Cu if np.all(np.isfinite(Cu)) else None)

    def zenith_azimuth_maps(self):
        """Zenith-angle and azimuth maps of every pixel, each (H, W) [rad]; NaN outside the image circle."""
        return self.camera.zenith_azimuth_maps()

    @property
    def heading_known(self) -> bool:
        """False where no sun and no mount prior gave the heading (``diagnostics["heading_known"]``;
        True for calibrations written before the flag existed)."""
        return bool((self.diagnostics or {}).get("heading_known", True))

    # -- serialisation ------------------------------------------------------------
    def to_dict(self) -> dict:
        return _jsonable({
            "format": FORMAT,
            "method": self.method,
            "camera": self.camera.to_dict(),
            "parameter_names": list(self.parameter_names),
            "parameters": self.parameters,
            "covariance": self.covariance,
            "residuals_px": self.residuals_px,
            "sigma0_px": self.sigma0_px,
            "rmse_px": self.rmse_px,
            "diagnostics": self.diagnostics,
        })

    @classmethod
    def from_dict(cls, d: dict) -> "Calibration":
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise InputError(f"format: expected {FORMAT!r}, got {got!r}")
        nan = float("nan")

        def arr(x, shape=None):
            a = np.array([[nan if v is None else v for v in row] for row in x] if x and isinstance(x[0], list)
                         else [nan if v is None else v for v in x], dtype=float)
            return a.reshape(shape) if shape is not None else a

        names = tuple(d.get("parameter_names", ()))
        return cls(
            camera=Camera.from_dict(d["camera"]),
            method=d["method"],
            parameter_names=names,
            parameters=arr(d.get("parameters", [])),
            covariance=arr(d.get("covariance", []), (len(names), len(names))),
            residuals_px=arr(d.get("residuals_px", []), (-1, 2)),
            sigma0_px=nan if d.get("sigma0_px") is None else d["sigma0_px"],
            rmse_px=nan if d.get("rmse_px") is None else d["rmse_px"],
            diagnostics=d.get("diagnostics", {}),
        )

    def to_json(self, path) -> pathlib.Path:
        """Write the calibration as JSON (atomically: temporary file, then rename)."""
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as fh:
                json.dump(self.to_dict(), fh, indent=1)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        return path

    @classmethod
    def from_json(cls, path) -> "Calibration":
        """Read a calibration written by :meth:`to_json`."""
        path = pathlib.Path(path)
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: not valid JSON ({exc})") from exc
        try:
            return cls.from_dict(d)
        except KeyError as exc:
            raise InputError(f"{path}: missing field {exc}") from exc


def calibration_from_fit(fit, method: str, diagnostics: dict | None = None) -> Calibration:
    """A :class:`Calibration` from a :class:`~allsky_core.calibration.model.CameraFit`."""
    return Calibration(
        camera=fit.camera,
        method=method,
        parameter_names=fit.parameter_names,
        parameters=fit.parameters,
        covariance=fit.covariance,
        residuals_px=fit.residuals_px,
        sigma0_px=fit.sigma0_px,
        rmse_px=fit.rmse_px,
        diagnostics={"projection": fit.projection, "n_points": int(len(fit.inliers)),
                     "n_inliers": int(fit.inliers.sum()), "aic": fit.aic, "bic": fit.bic,
                     "outliers": np.nonzero(~fit.inliers)[0].tolist(), **(diagnostics or {})},
    )
