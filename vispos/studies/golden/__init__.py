"""Golden frame sets: rendered frames with their ground truth and the pipelines' outputs, recorded once and
checked later for renderer drift, pipeline drift and accuracy (``vispos frames record|check``, the pytest plugin).

Modules: :mod:`~vispos.studies.golden.frames` (how each frame is rendered or derived from its recipe),
:mod:`~vispos.studies.golden.pipelines` (the detector interface and the paper's pipelines behind it),
:mod:`~vispos.studies.golden.manifest` (the set's format), :mod:`~vispos.studies.golden.tolerances`,
:mod:`~vispos.studies.golden.record`, :mod:`~vispos.studies.golden.check` and
:mod:`~vispos.studies.golden.pytest_plugin`. The format is described in ``docs/golden-frames.md``.
"""
