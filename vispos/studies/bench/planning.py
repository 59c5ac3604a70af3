"""The planning benchmark (``vispos bench planning [--sizes 100,1000,10000] [--repeats R] --json F``): the four
searches side by side.

Runs :func:`planning.bench.bench_planning_details` (synthetic action graphs of about the requested node
counts, generated from longer paths; see :mod:`planning.bench` for how they are made and timed) and writes,
for each of ``pareto``, ``dp``, ``fpas`` and ``conservative``, a map from node count (``"100"``, ...) to
milliseconds (the stable format of docs/planning.md), plus ``graphs`` (actual node / edge counts and path lengths),
``results`` (each method's outcome), ``labels_kept`` (labels kept per node by pareto's exact pass and by
its seed's last pass, ``pareto_seed``, and the entries per node of dp's table: total, max, mean, nodes),
``turn_costs`` (pareto and fpas with non-integer turn costs, on the sizes up to 1000), ``repeats`` and
``machine``. Goals (docs/benchmarks.md): pareto on 1000 nodes within 0.3 s and on 10000 within 10 s, dp on 10000
within 10 s.
"""

from __future__ import annotations

from typing import Any

from planning.bench import METHODS, bench_planning_details
from vispos.studies.bench.common import machine_info

__all__ = ["GOALS_MS", "GOAL_PARETO_1000_MS", "bench_planning", "format_planning", "parse_sizes"]

GOAL_PARETO_1000_MS = 300.0
#: ``(method, requested size): ms`` -- the medians to stay within
GOALS_MS = {("pareto", "1000"): GOAL_PARETO_1000_MS, ("pareto", "10000"): 10000.0, ("dp", "10000"): 10000.0}


def parse_sizes(text: str) -> list[int]:
    """``"100,1000"`` -> ``[100, 1000]``; ValueError naming ``--sizes`` for anything else."""
    try:
        sizes = [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise ValueError(f"--sizes must be comma-separated node counts, got {text!r}") from None
    if not sizes or any(n < 10 for n in sizes):
        raise ValueError(f"--sizes must list node counts >= 10, got {text!r}")
    return sizes


def bench_planning(sizes: list[int], repeats: int | None) -> dict[str, Any]:
    """The four searches timed on graphs of about ``sizes`` nodes (:func:`planning.bench.bench_planning_details`,
    ``repeats`` runs each, its default when None): the record of the module docstring, with the goals judged."""
    if repeats is not None and repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {repeats}")
    details = bench_planning_details(sizes, repeats)
    result: dict[str, Any] = {m: details["ms"][m] for m in METHODS}
    result.update(
        {
            "graphs": details["graphs"],
            "results": details["results"],
            "turn_costs": details["turn_costs"],
            "labels_kept": {m: v for m, v in details["labels_kept"].items() if v},
            "repeats": repeats,
            "machine": machine_info(),
            "unit": "ms (median wall-clock)",
        }
    )
    goals = {(m, n): ms for (m, n), ms in GOALS_MS.items() if n in result[m]}
    if goals:
        result["goal"] = {f"{m}_{n}_ms_max": ms for (m, n), ms in goals.items()}
        result["goal"]["met"] = all(result[m][n] <= ms for (m, n), ms in goals.items())
    return result


def format_planning(result: dict[str, Any]) -> str:
    """The table of :func:`bench_planning`: per graph its nodes, edges and each method's milliseconds."""
    lines = [f"{'nodes':>8} {'edges':>9} " + " ".join(f"{m:>13}" for m in METHODS) + "   (ms)"]
    for key, g in result["graphs"].items():
        lines.append(
            f"{g['nodes']:>8} {g['edges']:>9} "
            + " ".join(f"{result[m][key]:>13.1f}" for m in METHODS)
            + f"   requested {key}"
        )
    return "\n".join(lines)
