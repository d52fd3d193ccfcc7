"""Monte Carlo noise removal: Intel Open Image Denoise (OIDN) on the linear radiance.

A path-traced frame at a few samples per pixel carries Monte Carlo noise that is not the
camera's: an estimator would read it as texture or sensor noise. ``render.denoise = true``
passes each frame's linear radiance (HDR) through OIDN's ``RT`` filter (``pyoidn``, the
official library's C API through cffi; CPU device) before the camera response
(:func:`synth.response.apply_response`) adds the camera's own noise. The pixels around the sun
are then replaced by their own many-sample render (:func:`synth.render.sun_window`), as without
denoising.

Radiance only, without albedo and normal guides: the ``aov`` integrator's albedo and normal at a
volume cloud are those of its null boundary mesh, the truth surface, which the camera does not
see (the visible edge lies where the optical depth builds up, inside it). Guiding by them would
paint the truth outline into the image. ``bench/bench_cloud_optics.py --part denoise`` measures
the equal-error speed-up and that the cloud edges do not move.
"""

from __future__ import annotations

import numpy as np

from allsky_core.errors import AllskyError


class DenoiseError(AllskyError):
    """The denoiser is missing or failed."""


def available() -> bool:
    """True when ``pyoidn`` imports."""
    try:
        import pyoidn  # noqa: F401, PLC0415
    except Exception:  # noqa: BLE001 - any import failure means not available
        return False
    return True


def denoise_radiance(radiance: np.ndarray, valid: np.ndarray | None = None, quality: str = "high") -> np.ndarray:
    """Denoised linear radiance (H, W, 3) float32; pixels outside ``valid`` are left as they are.

    Raises
    ------
    DenoiseError
        ``pyoidn`` cannot be imported, or OIDN fails.
    """
    try:
        import pyoidn  # noqa: PLC0415
    except Exception as exc:  # noqa: BLE001
        raise DenoiseError(f"render.denoise: the OIDN denoiser (package 'pyoidn') is not available ({exc}); "
                           "install it ('pip install pyoidn') or set render.denoise = false") from None
    rad = np.ascontiguousarray(np.nan_to_num(np.maximum(radiance[..., :3], 0.0), nan=0.0), np.float32)
    try:
        out = pyoidn.denoise(rad, hdr=True, quality=quality)
    except Exception as exc:  # noqa: BLE001
        raise DenoiseError(f"render.denoise: OIDN failed: {exc}") from None
    out = np.maximum(np.asarray(out, np.float32), 0.0)
    if valid is not None:
        out = np.where(valid[..., None], out, radiance[..., :3])
    return out
