"""The validation harness: estimate, score, factorial studies on Dask, reports and regression.

* :func:`synth.harness.observation.load_observation` -> :class:`SceneObservation` (no truth reachable);
* :func:`synth.harness.estimate.estimate_scene` / :func:`estimate_dir` -> ``estimates.json``;
* :func:`synth.harness.score.score_dir` -> ``score.json``;
* :func:`synth.harness.study.load_study` / :func:`run_study` -> study folder with results and report;
* :func:`synth.harness.regress.regress` -> pass/fail against ``renders/reference/bounds.toml``.
"""
