"""What a report section builder gets (:class:`Context`) and what it is (:data:`SectionBuilder`): the
interface between ``vispos reproduce`` (:mod:`vispos.cli.reproduce`, which runs the builders) and the
figure modules (which build the sections)."""

from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.scenario import Scenario
from sim.testbed import Testbed
from vispos.report.html import Section

__all__ = ["Context", "SectionBuilder"]


@dataclass
class Context:
    """What a section builder gets: the scenario, its testbed, the output folder, the quick flag and the
    run's seed (derive generators with :meth:`rng`, so each section's draws do not depend on the others)."""

    scenario: Scenario
    testbed: Testbed
    out_dir: Path
    quick: bool
    seed: np.random.SeedSequence

    def rng(self, name: str) -> np.random.Generator:
        """A generator for the stream ``name`` (same seed and name: same draws, whatever ran before)."""
        child = np.random.SeedSequence(self.seed.entropy, spawn_key=(*self.seed.spawn_key, zlib.crc32(name.encode())))
        return np.random.default_rng(child)

    def path(self, relative: str) -> Path:
        """The path of an output file under the report folder (its folders created)."""
        path = self.out_dir / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        return path


SectionBuilder = Callable[[Context], Section]
"""A report section builder: the section from the run's context."""
