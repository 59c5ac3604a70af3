"""Golden frame sets: rendered frames with their ground truth and the pipelines' outputs, recorded once and
checked later for renderer drift, pipeline drift and accuracy (``vispos frames record|check``, the pytest plugin).

Modules: :mod:`~experiments.golden.frames` (how each frame is rendered or derived from its recipe),
:mod:`~experiments.golden.pipelines` (the detector interface and the paper's pipelines behind it),
:mod:`~experiments.golden.manifest` (the set's format), :mod:`~experiments.golden.tolerances`,
:mod:`~experiments.golden.record`, :mod:`~experiments.golden.check` and
:mod:`~experiments.golden.pytest_plugin`. The format is described in ``docs/golden-frames.md``.
"""
