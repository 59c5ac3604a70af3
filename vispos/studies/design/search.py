"""The search for a layout: SciPy's differential evolution over a :class:`vispos.studies.design.space.DesignSpace`, and
the baselines it is compared with.

:func:`evolve` minimises an objective of layout vectors evaluated in batches (``vectorized=True``: each
generation's trial layouts in one call), seeded, without the gradient polish (the objective is a step function of
the layout), with a given start layout (the caller's: the better of the scenario's own and the best random one) in
the first population. A callback stops the
search after the generation that brings it nearest the time budget: when the next one, as long as the last, would end
more than half a generation past it. A progress display (:mod:`vispos.progress`) counts the budget's seconds.

Baselines: :func:`grid_layout` -- the cameras at the centres of a regular grid of cells over the room (moved to the
nearest allowed point), yaw 0, the catalogue's lenses in turn; the sheets spread evenly along the free faces at the
on-board camera's height (clipped to the band) -- and :func:`random_best`, the best of N random layouts without
violations.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from vispos.progress import progress_bar
from vispos.studies.design.space import DesignSpace

__all__ = ["SearchResult", "batch_evaluator", "default_workers", "evolve", "grid_layout", "random_best"]

Objective = Callable[[np.ndarray], np.ndarray]


@dataclass
class SearchResult:
    """What a search found: the best vector ``x`` and its objective ``value``, the layouts evaluated, the generations,
    the wall time (s), why it stopped and the best value after each generation."""

    x: np.ndarray
    value: float
    evaluations: int
    generations: int
    wall_s: float
    stopped: str
    history: list[float] = field(default_factory=list)

    @property
    def layouts_per_min(self) -> float:
        """Layouts evaluated per minute of wall time."""
        return 60.0 * self.evaluations / max(self.wall_s, 1e-9)


_SHARED: dict[str, Objective] = {}


def _evaluate_shared(X: np.ndarray) -> np.ndarray:
    """A pool worker's evaluation of layout columns ``X`` by the objective it inherited at the fork."""
    return np.atleast_1d(_SHARED["objective"](X))


@contextlib.contextmanager
def batch_evaluator(objective: Objective, workers: int) -> Iterator[Objective]:
    """``objective`` over batches of layout columns, split over ``workers`` forked processes (1, or a platform
    without fork: in this process). The workers inherit the objective (its tables) at the fork; only the layout
    vectors and the values travel."""
    import multiprocessing

    if workers <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        yield objective
        return
    _SHARED["objective"] = objective
    pool = multiprocessing.get_context("fork").Pool(workers)
    try:

        def evaluate(x: np.ndarray) -> np.ndarray:
            X = np.asarray(x, dtype=float)
            if X.ndim == 1 or X.shape[1] < 2 * workers:
                return objective(X)
            parts = pool.map(_evaluate_shared, np.array_split(X, workers, axis=1))
            return np.concatenate(parts)

        yield evaluate
    finally:
        pool.terminate()
        pool.join()
        _SHARED.clear()


class _Counted:
    """The objective, counting the layouts it evaluates."""

    def __init__(self, objective: Objective) -> None:
        self.objective, self.count = objective, 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        X = np.asarray(x, dtype=float)
        self.count += 1 if X.ndim == 1 else X.shape[1]
        return self.objective(X)


def evolve(
    space: DesignSpace,
    objective: Objective,
    budget_s: float,
    seed: int,
    *,
    x0: np.ndarray | None = None,
    popsize: int = 8,
    desc: str = "design",
    workers: int | None = None,
) -> SearchResult:
    """Differential evolution of ``objective`` over ``space`` for at most ``budget_s`` seconds (module docstring),
    each generation's layouts split over ``workers`` processes (default: the machine's cores, at most 2 per
    :func:`batch_evaluator`)."""
    from scipy.optimize import differential_evolution

    if not (math.isfinite(budget_s) and budget_s > 0.0):
        raise ValueError(f"--budget-s must be a positive time, got {budget_s}")
    stack = contextlib.ExitStack()
    counted = _Counted(
        stack.enter_context(batch_evaluator(objective, default_workers() if workers is None else workers))
    )
    bar = progress_bar(max(1, round(budget_s)), desc, unit="s")
    t0 = time.monotonic()
    marks = [t0]
    history: list[float] = []
    state = {"stopped": "converged", "shown": 0}

    def callback(intermediate_result: object) -> bool:
        now = time.monotonic()
        marks.append(now)
        history.append(float(getattr(intermediate_result, "fun", np.nan)))
        shown = min(round(now - t0), max(1, round(budget_s)))
        bar.update(shown - state["shown"])
        state["shown"] = shown
        gen = marks[-1] - marks[-2] if len(marks) > 2 else 0.5 * (now - t0)  # the first mark: init + 1 generation
        if now - t0 + 0.5 * gen > budget_s:
            state["stopped"] = "budget"
            return True
        return False

    try:
        res = differential_evolution(
            counted,
            space.bounds(),
            seed=np.random.default_rng(seed),
            popsize=popsize,
            maxiter=100_000,
            tol=0.0,
            atol=0.0,
            polish=False,
            init="latinhypercube",
            updating="deferred",
            vectorized=True,
            callback=callback,
            x0=x0,
        )
    finally:
        bar.close()
        stack.close()
    return SearchResult(
        np.asarray(res.x, dtype=float),
        float(res.fun),
        counted.count,
        max(len(marks) - 1, 0),
        time.monotonic() - t0,
        state["stopped"],
        history,
    )


def default_workers() -> int:
    """The processes a search evaluates its layouts in: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


def grid_layout(space: DesignSpace, robot_camera_z: float) -> np.ndarray:
    """The regular-grid baseline's vector (module docstring)."""
    sc = space.scenario
    sx, sy = sc.room.size
    k = space.n_cameras
    out: list[float] = []
    if k:
        cols = max(1, math.ceil(math.sqrt(k * sx / sy)))
        rows = math.ceil(k / cols)
        allowed = space.allowed_lattice(0.05)
        for i in range(k):
            r, c = divmod(i, cols)
            n_in_row = min(cols, k - r * cols)
            p = np.array([(c + 0.5) * sx / n_in_row, (r + 0.5) * sy / rows])
            q = allowed[np.argmin(np.linalg.norm(allowed - p, axis=1))]
            out += [float(q[0]), float(q[1]), 0.0]
            if space.lens_genes:
                out.append(i % len(space.catalogue) + 0.5)
    z = float(np.clip(robot_camera_z, *space.heights))
    for i in range(space.n_landmarks):
        out += [(i + 0.5) * space.free_length / space.n_landmarks, z]
    return np.asarray(out, dtype=float)


def random_best(
    space: DesignSpace, objective: Objective, n: int, rng: np.random.Generator, workers: int | None = None
) -> tuple[np.ndarray, float, float]:
    """The best of ``n`` random layouts without violations: its vector, its objective and the wall time (s)."""
    t0 = time.monotonic()
    X = np.stack([space.random(rng) for _ in range(n)], axis=1)
    with batch_evaluator(objective, default_workers() if workers is None else workers) as evaluate:
        values = np.asarray(evaluate(X), dtype=float)
    i = int(np.argmin(values))
    return X[:, i], float(values[i]), time.monotonic() - t0
