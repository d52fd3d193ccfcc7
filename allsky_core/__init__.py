"""allsky_core: estimators for all-sky (fisheye) cameras.

Pure numpy / scipy / OpenCV. Never imports :mod:`synth` or Mitsuba and never
reads ground truth. Conventions are written down once in ``docs/conventions.md``.
"""

from allsky_core.errors import (  # noqa: F401
    AllskyError,
    BelowHorizonError,
    DegenerateGeometryError,
    ImageShapeError,
    InputError,
    NoDetectionError,
    NoOverlapError,
    TooFewPointsError,
)
from allsky_core.lens import PROJECTIONS, Lens  # noqa: F401
from allsky_core.camera import Camera, Mount  # noqa: F401

__version__ = "0.1.0"
