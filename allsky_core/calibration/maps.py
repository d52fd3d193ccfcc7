"""Zenith-angle and azimuth maps of every pixel from a calibrated model.

They replace the thesis's ``inc_ang`` grid (appendix A lines 19-26), which
assumed an equidistant lens with 180 deg over the crop's diagonal; see
:mod:`allsky_core.calibration.thesis` for that grid itself.
"""

from __future__ import annotations

import numpy as np

from allsky_core.camera import Camera, zenith_azimuth_from_enu
from allsky_core.errors import InputError


def zenith_azimuth_maps(calibration):
    """Zenith angle and azimuth (clockwise from north) of every pixel centre.

    Parameters
    ----------
    calibration : Calibration, ThesisCalibration or Camera
        Anything with a ``camera`` (or a camera itself).

    Returns
    -------
    zenith_rad, azimuth_rad : ndarray of shape (H, W)
        [rad]; NaN outside the image circle.
    """
    cam = getattr(calibration, "camera", calibration)
    if not isinstance(cam, Camera):
        raise InputError(f"calibration: expected a Calibration or Camera, got {type(calibration).__name__}")
    return cam.zenith_azimuth_maps()


def zenith_sigma_map(calibration, step_px: int = 8) -> np.ndarray:
    """Standard error of the zenith angle of every pixel from the calibration's covariance.

    First-order propagation ``sigma^2 = j C j^T`` with ``j`` the numerical
    derivative of a pixel's zenith angle with respect to the calibrated
    parameters, evaluated every ``step_px`` pixels and interpolated (nearest)
    to the full image.

    Parameters
    ----------
    calibration : Calibration
        With ``parameter_names`` of :mod:`allsky_core.calibration.model` and a covariance.
    step_px : int
        Sampling step [px].

    Returns
    -------
    ndarray of shape (H, W)
        [rad]; NaN outside the image circle or where a parameter's variance is unknown.
    """
    from allsky_core.calibration.model import mount_from_angles
    from allsky_core.lens import Lens

    cam = calibration.camera
    lens = cam.lens
    names = list(calibration.parameter_names)
    x0 = np.array(calibration.parameters, float)
    C = np.array(calibration.covariance, float)
    ok = np.isfinite(np.diag(C))
    C = np.where(np.isfinite(C), C, 0.0)
    vv, uu = np.mgrid[0 : lens.height : step_px, 0 : lens.width : step_px]
    pix = np.stack([uu, vv], axis=-1).astype(float)

    def zen(x):
        vals = dict(zip(names, x))
        k = tuple(vals[f"k{i + 1}"] for i in range(4) if f"k{i + 1}" in vals)
        ln = Lens(lens.projection, vals.get("f_px", lens.f_px), vals.get("cx", lens.cx), vals.get("cy", lens.cy),
                  lens.width, lens.height, lens.fov_deg, k if lens.projection == "polynomial" else ())
        te = vals.get("tilt_east_deg", 0.0)
        tn = vals.get("tilt_north_deg", 0.0)
        c = Camera(ln, mount_from_angles(vals.get("heading_deg", cam.mount.heading_deg), te, tn))
        d, valid = c.unproject(pix)
        z, _ = zenith_azimuth_from_enu(d)
        z[~valid] = np.nan
        return z

    z0 = zen(x0)
    var = np.zeros_like(z0)
    J = []
    for i in range(len(x0)):
        if not ok[i]:
            J.append(np.zeros_like(z0))
            continue
        h = 1e-4 * max(1.0, abs(x0[i])) if names[i] != "f_px" else 1e-4 * x0[i]
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        J.append((zen(xp) - zen(xm)) / (2 * h))
    J = np.stack(J, axis=-1)
    var = np.einsum("...i,ij,...j->...", J, C, J)
    sig = np.sqrt(np.maximum(var, 0.0))
    sig[~np.isfinite(z0)] = np.nan
    full = np.repeat(np.repeat(sig, step_px, axis=0), step_px, axis=1)[: lens.height, : lens.width]
    return full
