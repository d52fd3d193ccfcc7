"""Cloud geometry from all-sky cameras (thesis sections 2.2.1-2.2.4, 3.1.2-3.1.5).

* :mod:`~allsky_core.geometry.triangulate`: least-squares closest point of K rays.
* :mod:`~allsky_core.geometry.cloudbase_one`: one camera, two frames and the wind (``cldbase1``);
  ``frame_station``: a later frame as one more station (the cloud moved by the wind).
* :mod:`~allsky_core.geometry.cloudbase_two`: two cameras, sparse stereo on the sphere (``cldbase2``).
* :mod:`~allsky_core.geometry.planesweep`: dense plane sweep over two or more cameras.
* :mod:`~allsky_core.geometry.network`: three or more stations, multi-ray triangulation.
* :mod:`~allsky_core.geometry.georef`: geo-referencing onto the base plane (``fe2recti``), location (one or two cameras), width.
* :mod:`~allsky_core.geometry.cloudtop`: cloud top by XOR exclusion and by top-edge elevation.
"""

from allsky_core.geometry.triangulate import ray_miss_distances, triangulate_rays  # noqa: F401
from allsky_core.geometry.results import CloudBaseEstimate, CloudBaseResult  # noqa: F401
from allsky_core.geometry.cloudbase_one import (  # noqa: F401
    cloud_base_one_camera,
    frame_station,
    heights_from_tracks,
    thesis_cldbase1,
    thesis_inclination_map,
    wind_displacement_m,
)
from allsky_core.geometry.cloudbase_two import (  # noqa: F401
    cloud_base_stereo_sparse,
    epipolar_residual_rad,
    thesis_cldbase2,
)
from allsky_core.geometry.planesweep import cloud_base_plane_sweep  # noqa: F401
from allsky_core.geometry.network import cloud_base_network  # noqa: F401
from allsky_core.geometry.georef import (  # noqa: F401
    CloudLocation,
    GeoMap,
    distance_bearing,
    georeference,
    locate_clouds,
    locate_clouds_pair,
    max_feret,
    pixels_to_plane,
    width_eq24,
)
from allsky_core.geometry.cloudtop import CloudTopEstimate, cloud_top_direct, cloud_top_xor  # noqa: F401
from allsky_core.geometry._common import DEFAULT_SEGMENTATION, baseline_enu, stations_enu  # noqa: F401
