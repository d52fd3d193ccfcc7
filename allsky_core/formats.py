"""Format tags of the files in ``docs/formats.md``, defined once."""

OBSERVATION_FORMAT = "allsky-observation/1"
TRUTH_FORMAT = "allsky-truth/1"
ESTIMATES_FORMAT = "allsky-estimates/1"
