"""Cloudiness: sky/cloud segmentation, masks, cloud fraction and overlay pictures.

Thesis sections 2.2.5 and 3.1.6. Pure numpy / scipy / OpenCV / scikit-image.
"""

from allsky_core.cloudiness.errors import (  # noqa: F401
    BlackFrameError,
    CloudBaseError,
    ColourRequiredError,
    MaskShapeError,
)
from allsky_core.cloudiness.segmentation import (  # noqa: F401
    METHODS,
    SegmentationResult,
    normalized_blue_red_ratio,
    red_blue_ratio,
    register_method,
    rgb_to_hsv_matlab,
    segment,
    segment_result,
)
