"""The validation harness: score, factorial studies on Dask, reports and regression.

The estimate pipeline itself is the field pipeline, :mod:`allsky_core.pipeline`
(observation -> calibration -> segmentation -> geometry -> records), which a station
computer runs without the renderer; the harness calls it on rendered scenes:

* :func:`allsky_core.pipeline.load_observation` -> :class:`SceneObservation` (no truth reachable);
* :func:`allsky_core.pipeline.estimate_scene` / :func:`estimate_dir` -> ``estimates.json``;
* :func:`synth.harness.score.score_dir` -> ``score.json``;
* :func:`synth.harness.study.load_study` / :func:`run_study` -> study folder with results and report;
* :func:`synth.harness.regress.regress` -> pass/fail against ``renders/reference/bounds.toml``.
"""
