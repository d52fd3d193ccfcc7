"""Estimate records: the rows of ``estimates.json`` (format ``allsky-estimates/1``).

Every value an estimator produces becomes one record with its 1-sigma
uncertainty and 95 % interval; an estimator that fails on a scene becomes a
record with ``status = "failed"`` and the reason, never a silent omission.
"""

from __future__ import annotations

import math
import traceback

import numpy as np

from allsky_core.formats import ESTIMATES_FORMAT  # noqa: F401 (re-exported)

#: z-value of a two-sided 95 % normal interval [-].
Z95 = 1.959963984540054


def _num(x):
    """A JSON-safe float (None for NaN/inf/None)."""
    if x is None:
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def jsonable(obj):
    """Convert numpy scalars/arrays, tuples and dataclasses to plain JSON types."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return _num(obj)
    if obj is None or isinstance(obj, (int, str)):
        return obj
    if hasattr(obj, "__dataclass_fields__"):
        import dataclasses  # noqa: PLC0415

        return jsonable({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)
                         if not isinstance(getattr(obj, f.name), np.ndarray)
                         or getattr(obj, f.name).size <= 16})
    return str(obj)


def ci95_from_sigma(estimate, sigma):
    """Normal 95 % interval ``estimate ± 1.96 sigma``, or None when either is unknown."""
    e, s = _num(estimate), _num(sigma)
    if e is None or s is None:
        return None
    return [e - Z95 * s, e + Z95 * s]


def record(estimator: str, method: str, quantity: str, station: str, estimate, sigma, *,
           cloud=None, pixel=None, blob=None, frame: int = 0, ci95=None, sigma_source: str = "estimator",
           diagnostics: dict | None = None) -> dict:
    """One successful estimate.

    Parameters
    ----------
    estimator, method, quantity : str
        What was estimated and how (e.g. ``cloud_base``, ``stereo_sparse``, ``cloud_base_altitude_m``).
    station : str
        Station name, or ``"A+B"`` for a pair (the first named station's image holds ``pixel``).
    estimate : float
        The value, in the unit its quantity name carries.
    sigma : float or None
        1-sigma uncertainty, same unit.
    cloud : str, optional
        The estimator's own cloud label.
    pixel : (u, v), optional
        A representative pixel of the cloud in the first named station's image [px].
    blob : list of (u, v), optional
        Several pixels of the cloud in that image [px] (the scorer takes a majority vote).
    frame : int
        Frame the pixel refers to [-].
    ci95 : (lo, hi), optional
        95 % interval; from ``sigma`` (normal) when not given.
    sigma_source : str
        Where sigma came from (``estimator``, ``spread``, ``propagation``, ``none``).
    diagnostics : dict, optional
        Anything else (number of matches, residuals).
    """
    ci = [_num(ci95[0]), _num(ci95[1])] if ci95 is not None else ci95_from_sigma(estimate, sigma)
    return {
        "estimator": estimator,
        "method": method,
        "quantity": quantity,
        "station": station,
        "cloud": None if cloud is None else str(cloud),
        "frame": int(frame),
        "pixel": None if pixel is None else [float(pixel[0]), float(pixel[1])],
        "blob": None if blob is None else [[float(u), float(v)] for u, v in blob],
        "status": "ok",
        "estimate": _num(estimate),
        "sigma": _num(sigma),
        "ci95": ci,
        "sigma_source": sigma_source if _num(sigma) is not None else "none",
        "diagnostics": jsonable(diagnostics or {}),
    }


def failed(estimator: str, method: str, station: str, exc_or_reason, *, quantity=None) -> dict:
    """A record for an estimator that could not run on this scene, with its reason."""
    if isinstance(exc_or_reason, BaseException):
        reason = f"{type(exc_or_reason).__name__}: {exc_or_reason}"
        tb = "".join(traceback.format_exception_only(type(exc_or_reason), exc_or_reason)).strip()
        from allsky_core.errors import AllskyError  # noqa: PLC0415

        diag = {"exception": type(exc_or_reason).__name__, "expected": isinstance(exc_or_reason, AllskyError)}
        if not isinstance(exc_or_reason, AllskyError):
            diag["traceback"] = "".join(traceback.format_tb(exc_or_reason.__traceback__)[-3:]) + tb
    else:
        reason, diag = str(exc_or_reason), {}
    return {
        "estimator": estimator,
        "method": method,
        "quantity": quantity,
        "station": station,
        "cloud": None,
        "frame": 0,
        "pixel": None,
        "blob": None,
        "status": "failed",
        "reason": reason,
        "estimate": None,
        "sigma": None,
        "ci95": None,
        "sigma_source": "none",
        "diagnostics": diag,
    }


def camera_quantities(camera) -> dict:
    """The scored calibration quantities of a camera: zenith pixel, horizon radius, heading, tilt."""
    pix, valid = camera.project(np.array([[0.0, 0.0, 1.0]]))
    lens = camera.lens
    return {
        "zenith_u_px": float(pix[0, 0]) if valid[0] else None,
        "zenith_v_px": float(pix[0, 1]) if valid[0] else None,
        "horizon_radius_px": float(lens.radius(math.pi / 2)),
        "heading_deg": float(camera.mount.heading_deg),
        "tilt_deg": float(camera.mount.tilt_deg),
    }
