"""Cloudiness: sky/cloud segmentation, masks, cloud fraction and overlay pictures.

Thesis sections 2.2.5 and 3.1.6. Pure numpy / scipy / OpenCV / scikit-image.

* :func:`segment` / :func:`segment_result` with the methods of :data:`METHODS`
  (``hsv_thesis``, ``rbr``, ``hyta``, ``csl``, ``clear_sky_fit``, ``clear_sky_colour``);
* :func:`sky_masks` (horizon, sun glare, obstacles);
* :func:`cloud_fraction` by pixel count, area on the cloud-base plane, solid angle, with its sigma from
  the :func:`pixels_in_doubt` (an edge ring :func:`fringe_ring_px` wide); :func:`okta`;
* :func:`write_overlay_png`;
* :func:`analyse_cloudiness`: all of the above for one frame.
"""

from allsky_core.cloudiness.errors import (  # noqa: F401
    BlackFrameError,
    CloudBaseError,
    ColourRequiredError,
    MaskShapeError,
)
from allsky_core.cloudiness.segmentation import (  # noqa: F401
    METHODS,
    ClearSkyLibrary,
    SegmentationResult,
    minimum_cross_entropy_threshold,
    normalized_blue_red_ratio,
    red_blue_ratio,
    register_method,
    rgb_to_hsv_matlab,
    segment,
    segment_result,
)
from allsky_core.cloudiness.clearsky_fit import (  # noqa: F401  (registers "clear_sky_fit")
    CAMERA_METHODS,
    camera_method_params,
    segment_clear_sky_fit,
)
from allsky_core.cloudiness.clearsky_colour import segment_clear_sky_colour  # noqa: F401,E402  (registers "clear_sky_colour")
from allsky_core.cloudiness.masks import (  # noqa: F401
    DEFAULT_ZENITH_MAX_DEG,
    SkyMasks,
    SunMask,
    horizon_mask,
    obstacle_mask,
    sky_masks,
    sun_glare_mask,
    sun_pixel,
    sun_position,
)
from allsky_core.cloudiness.obstacles import ObstacleMask, obstacle_mask_from_images  # noqa: F401
from allsky_core.cloudiness.pixelgeometry import pixel_footprint_areas, pixel_solid_angles  # noqa: F401
from allsky_core.cloudiness.fraction import (  # noqa: F401
    CLOUD_FRINGE_DEG,
    DEFINITIONS,
    CloudFraction,
    cloud_fraction,
    cloud_fractions,
    fringe_ring_px,
    okta,
    pixels_in_doubt,
)
from allsky_core.cloudiness.overlay import overlay_image, write_overlay_png  # noqa: F401
from allsky_core.cloudiness.analysis import CloudinessResult, analyse_cloudiness  # noqa: F401
