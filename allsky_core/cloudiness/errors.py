"""Named exceptions of :mod:`allsky_core.cloudiness` (subclasses of :mod:`allsky_core.errors`)."""

from allsky_core.errors import ImageShapeError, InputError


class ColourRequiredError(ImageShapeError):
    """A colour (H, W, 3) image was needed but a grey or single-channel one was given."""


class BlackFrameError(InputError):
    """The frame is black (no light) in every usable pixel."""


class MaskShapeError(ImageShapeError):
    """A mask does not have the image's shape (H, W) or is not boolean-like."""


class CloudBaseError(InputError):
    """A cloud-base altitude is not finite and above the station."""
