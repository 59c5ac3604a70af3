"""A recorded golden set as Python objects, for tests that run a detector on its frames.

:func:`load_frames` reads a set's manifest (nothing else until asked) into :class:`GoldenFrame` objects: each
gives its images (checked against their sha256), the detector ``context`` of the interface
(:mod:`vispos.studies.golden.pipelines`), and what a detector's output says against the ground truth and against
the recorded output of the paper's pipelines.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from vispos.studies.golden.manifest import read_images, read_manifest

__all__ = ["GoldenFrame", "load_frames"]


@cache
def _manifest(folder: str) -> dict[str, Any]:
    """The manifest of the set in ``folder``, read once."""
    return read_manifest(folder)


@cache
def _contexts(folder: str) -> Any:
    """The detector contexts of the set in ``folder`` (its scenario loaded once, when first asked)."""
    from vispos.studies.golden.check import set_scenario
    from vispos.studies.golden.pipelines import Contexts

    return Contexts(set_scenario(Path(folder), _manifest(folder)))


@dataclass(frozen=True)
class GoldenFrame:
    """One frame of a golden set: ``id``, ``kind`` ("overhead" / "onboard"), ``case`` ("nominal", or the
    adversarial "swapped", "noise", "turned_90"), ``truth`` (``pose``, ``refuse``, ``points_px``, ...),
    ``recorded`` (the paper's pipelines' output when the set was recorded) and ``inputs``; ``folder`` the set's."""

    folder: str
    id: str
    kind: str
    case: str
    truth: Mapping[str, Any] = field(repr=False)
    recorded: Mapping[str, Any] = field(repr=False)
    inputs: Mapping[str, Any] = field(repr=False)

    def images(self) -> dict[str, np.ndarray]:
        """The stored images: ``on``, ``off`` (grey) or ``frame`` (RGB), checked against their sha256."""
        manifest = _manifest(self.folder)
        entry = next(f for f in manifest["frames"] if f["id"] == self.id)
        return read_images(self.folder, manifest, entry)

    def context(self) -> dict[str, Any]:
        """The detector interface's ``context`` of this frame."""
        return _contexts(self.folder)(self.id, self.kind, self.inputs)

    def run(self, detector: Any = None) -> dict[str, Any]:
        """``detector``'s output on the stored images (None: the paper's pipelines), checked against the
        interface."""
        from vispos.studies.golden.pipelines import OurPipelines, run_detector

        return run_detector(detector or OurPipelines(), self.kind, self.images(), self.context())

    def accuracy(self, output: Mapping[str, Any]) -> dict[str, Any]:
        """``output`` (of :meth:`run`) against the ground truth: ``fix``, ``refuse``, ``position_error_m``,
        ``heading_error_rad``, ``points_error_px`` (:func:`vispos.studies.golden.compare.accuracy`)."""
        from vispos.studies.golden.compare import accuracy, target

        return accuracy(target(self.kind, output, self.truth), self.truth)

    def moved(self, output: Mapping[str, Any], tolerances: Mapping[str, float] | None = None) -> list[dict[str, Any]]:
        """What of ``output`` moved from the recorded output beyond ``tolerances`` (default: the defaults of
        :mod:`vispos.studies.golden.tolerances`); [] when nothing did."""
        from vispos.studies.golden.compare import drift, target
        from vispos.studies.golden.tolerances import DEFAULT_TOLERANCES

        recorded, now = target(self.kind, self.recorded, self.truth), target(self.kind, output, self.truth)
        return drift(recorded, now, tolerances or DEFAULT_TOLERANCES)


def load_frames(folder: str | Path, only: Sequence[str] | None = None) -> list[GoldenFrame]:
    """The frames of the golden set in ``folder`` (those whose id matches a glob of ``only``, if given)."""
    manifest = _manifest(str(folder))
    return [
        GoldenFrame(str(folder), f["id"], f["kind"], f["case"], f["truth"], f["outputs"], f["inputs"])
        for f in manifest["frames"]
        if only is None or any(fnmatch.fnmatchcase(f["id"], p) for p in only)
    ]
