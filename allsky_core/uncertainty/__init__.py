"""Uncertainty of all-sky-camera estimates.

* :mod:`~allsky_core.uncertainty.intervals` - ``Uncertain``, ``Interval``, 95 % intervals;
* :mod:`~allsky_core.uncertainty.thesis` - the thesis's section 1.4 analysis (eq. 1.21-1.33)
  and its full-covariance version;
* :mod:`~allsky_core.uncertainty.propagation` - first-order propagation (full Jacobian) and Monte Carlo;
* :mod:`~allsky_core.uncertainty.nonlinear` - sampled propagation (robust σ, percentile intervals) and the
  unscented transform, where first order fails (cloud base ∝ 1/parallax at large relative σ);
* :mod:`~allsky_core.uncertainty.chain` - estimator chains calibration -> zenith map -> cloud base ->
  position -> width, with their covariance (station GPS error and polynomial k included on request);
* :mod:`~allsky_core.uncertainty.lsq` - least-squares adjustment precision (a-posteriori variance
  factor, parameter covariance) for triangulation and calibration;
* :mod:`~allsky_core.uncertainty.montecarlo` - Monte Carlo validation of the predictions;
* :mod:`~allsky_core.uncertainty.planning` - predicted uncertainty maps and a recommended baseline;
* :mod:`~allsky_core.uncertainty.studies` - factor studies after seed 001 (calibration, error types, geometry);
* :mod:`~allsky_core.uncertainty.estimates` - cloud-level σ (random + common calibration part) and
  ``estimates.json`` records with ``sigma`` and ``ci95``.
"""

from allsky_core.uncertainty.intervals import (  # noqa: F401
    Z95,
    Interval,
    Uncertain,
    check_covariance,
    check_sigma,
    ci95_from_sigma,
    interval_from_ellipse_bounds,
    interval_from_samples,
    interval_rectangular_normal,
    interval_vector_magnitude,
)
from allsky_core.uncertainty.propagation import (  # noqa: F401
    Propagated,
    monte_carlo,
    numerical_jacobian,
    propagate,
    propagate_independent,
)
