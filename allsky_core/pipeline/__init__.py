"""The field pipeline: a station computer's way from observations to estimates, without the renderer.

Stages, each in its own module, run in order by :func:`~allsky_core.pipeline.estimate.estimate_scene`:

* :mod:`~allsky_core.pipeline.observation`: ``observation.json`` and the images of every
  station (:func:`load_observation` -> :class:`SceneObservation`; no truth reachable);
* calibration per station (image circle, projection, heading and tilt from the sun, or the
  partner station's view of the same clouds);
* :mod:`~allsky_core.pipeline.masks`: one cloud segmentation per frame, shared by every estimator;
* cloud base (two cameras, one camera with the wind, the network), cloudiness, cloud position
  and width, cloud top;
* :mod:`~allsky_core.pipeline.uncertainty`: each record's sigma with the calibration's share;
* :mod:`~allsky_core.pipeline.records`: the ``allsky-estimates/1`` records (``docs/formats.md``).
"""

from allsky_core.pipeline.estimate import EstimateOptions, estimate_dir, estimate_scene
from allsky_core.pipeline.observation import SceneObservation, load_observation

__all__ = ["EstimateOptions", "SceneObservation", "estimate_dir", "estimate_scene", "load_observation"]
