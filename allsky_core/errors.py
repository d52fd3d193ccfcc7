"""Named exceptions shared by every estimator.

Degenerate input fails one way everywhere: a subclass of :class:`AllskyError`
whose message names the offending field, file or value and what was expected.
"""


class AllskyError(Exception):
    """Base class of every error raised by allsky."""


class InputError(AllskyError, ValueError):
    """An argument, field or file does not have the expected form."""


class ImageShapeError(InputError):
    """An image has the wrong shape, number of channels or dtype."""


class BelowHorizonError(InputError):
    """A direction or pixel lies outside the lens's field of view."""


class TooFewPointsError(InputError):
    """An estimator was given fewer points than it needs."""


class DegenerateGeometryError(InputError):
    """Collinear points, a zero baseline, parallel rays or similar."""


class NoDetectionError(AllskyError):
    """Nothing usable was found in an image (no circle, no sun, no features)."""


class NoOverlapError(AllskyError):
    """Two views do not share any usable part of the sky."""
