"""Bridge to OpenCV's fisheye (Kannala-Brandt) camera model, for cross-checks.

``cv2.fisheye`` maps a camera-frame point with ``theta = atan(r / z)`` to
``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)`` and
``u = fx theta_d x / r + cx`` (OpenCV documentation, "Fisheye camera model").
That is :class:`allsky_core.lens.Lens` ``"polynomial"`` with ``fx = fy = f_px``
and ``D = (k1, k2, k3, k4)``, valid below 90 deg from the axis (``z > 0``).
"""

from __future__ import annotations

import numpy as np

from allsky_core.errors import BelowHorizonError, InputError
from allsky_core.lens import Lens


def kannala_brandt_opencv(lens: Lens):
    """OpenCV camera matrix K (3, 3) and distortion D (4,) of a polynomial or equidistant lens."""
    if lens.projection not in ("polynomial", "equidistant"):
        raise InputError(f"lens.projection: OpenCV's fisheye model is Kannala-Brandt; got {lens.projection!r}")
    K = np.array([[lens.f_px, 0.0, lens.cx], [0.0, lens.f_px, lens.cy], [0.0, 0.0, 1.0]])
    D = np.zeros(4)
    D[: len(lens.k)] = lens.k
    return K, D


def project_points_opencv(lens: Lens, directions_cam) -> np.ndarray:
    """Pixels of camera-frame directions through ``cv2.fisheye.projectPoints`` (N, 2) [px].

    Raises
    ------
    BelowHorizonError
        A direction at or beyond 90 deg from the optical axis (OpenCV needs z > 0).
    """
    import cv2

    d = np.asarray(directions_cam, float).reshape(-1, 3)
    if np.any(d[:, 2] <= 0):
        raise BelowHorizonError("directions_cam: OpenCV's fisheye model needs z > 0 (theta < 90 deg)")
    K, D = kannala_brandt_opencv(lens)
    pts, _ = cv2.fisheye.projectPoints(d.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    return pts.reshape(-1, 2)
