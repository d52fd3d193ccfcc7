"""Camera calibration: image circle and horizon, lens projection, orientation, precision.

Pure numpy / scipy / OpenCV (pvlib for the sun's position). Public API:

* :class:`Calibration` - frozen result (camera, covariance, residuals), JSON round trip.
* :func:`auto_calibrate` - one sky image: circle -> principal point and scale, sun -> heading;
  :class:`MountPrior` - the nominal mount it gates the sun heading against (no prior and no sun:
  the heading is unknown, :attr:`Calibration.heading_known`).
* :func:`rim_profiles` - sector profiles across an image circle's rim, to check a circle against;
  :func:`rim_circle` - the best circle through that rim.
* :func:`calibrate_grid` - marker grid at known 3-D positions -> full camera, projection chosen by BIC.
* :func:`calibrate_sun_track` - sun centroids at known UTC times -> full camera.
* :func:`sun_quantisation_sigma_px` - expected centroid error of a saturated, bloomed sun on a lens.
* :func:`fit_camera`, :func:`select_projection` - the least-squares adjustment itself;
  :func:`normalised_residual_chi2` - each point's residual over its standard error and redundancy.
* :func:`fit_circle_pratt`, :func:`fit_circle_taubin`, :func:`fit_circle_geometric`,
  :func:`fit_circle_robust`, :func:`detect_image_circle`, :func:`detect_horizon`,
  :func:`edge_centre_sigma_px` (a circle centre's standard error from a sector jackknife),
  :func:`circle_above_horizon` (the image circle from the rim points with sky inside them).
* :func:`zenith_azimuth_maps`, :func:`zenith_sigma_map`.
* :func:`thesis_calibration`, :class:`ThesisCalibration` - the thesis's method, for bias studies.
* :func:`heading_from_partner` - a station's heading from a partner station's view of the same
  clouds (the spherical epipolar constraint), when the sun is hidden.
"""

from allsky_core.calibration.auto import MountPrior, auto_calibrate  # noqa: F401
from allsky_core.calibration.circle import (  # noqa: F401
    CircleFit,
    fit_circle_geometric,
    fit_circle_pratt,
    fit_circle_robust,
    fit_circle_taubin,
)
from allsky_core.calibration.edges import (  # noqa: F401
    circle_above_horizon,
    detect_horizon,
    RimProfiles,
    detect_image_circle,
    rim_circle,
    rim_profiles,
    edge_centre_sigma_px,
    radial_edge_points,
    srgb_to_linear,
)
from allsky_core.calibration.grid import GridLayout, calibrate_grid, detect_markers, match_markers  # noqa: F401
from allsky_core.calibration.maps import zenith_azimuth_maps, zenith_sigma_map  # noqa: F401
from allsky_core.calibration.model import (  # noqa: F401
    CameraFit,
    ProjectionSelection,
    fit_camera,
    normalised_residual_chi2,
    select_projection,
)
from allsky_core.calibration.opencv import kannala_brandt_opencv, project_points_opencv  # noqa: F401
from allsky_core.calibration.relative import PartnerHeading, heading_from_partner  # noqa: F401
from allsky_core.calibration.result import Calibration, calibration_from_fit  # noqa: F401
from allsky_core.calibration.sun import (  # noqa: F401
    SunDetection,
    SunHeading,
    detect_sun,
    heading_from_sun,
    sun_direction_enu,
    sun_quantisation_sigma_px,
    sun_zenith_azimuth,
)
from allsky_core.calibration.suntrack import calibrate_sun_track  # noqa: F401
from allsky_core.calibration.thesis import ThesisCalibration, ThesisCorrectedCamera, thesis_calibration  # noqa: F401
