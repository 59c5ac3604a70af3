"""``vispos bench campaign``: campaign throughput (trials per second) with 1 and with 2 worker processes.

The same small campaign in the nominal world (:data:`BENCH_POSES` poses of the sensor's design, ``--trials`` trials
in all, its setup -- the shipped overhead calibrations -- done first and not timed, split in
tasks of :data:`TASKS_PER_POSE` chunks per pose) runs on two process pools (spawn) kept open side by side, one
with 1 worker and one with 2. Warm-up is excluded: before any timing every worker has started, built its
testbed and run one trial of each aid (camera or landmark) of the campaign, so its fish-eye tables are built
(:func:`_warm_up`). Then the timed runs alternate, 1 worker then 2, ``--repeats`` times; each is the wall time
from the first submit to the last result (records kept in memory, not written). Every repeat runs NEW trials
(trial indices ``r * T/4 ...`` of each pose; the warm-up uses yet another one): a fish-eye region-of-interest
plan is cached per ROI in each process, so re-running the same trials would time warm caches that a campaign
(fresh prior, fresh ROI every trial) never has. Both pools run the same trials in a repeat. ``trials_per_s_W``
is the median over the repeats, ``speedup_2`` = ``trials_per_s_2 / trials_per_s_1`` (goal >= :data:`GOAL_SPEEDUP`).
The run also checks that both pools gave identical records. The machine's load average before and after is reported:
the 2 cores here are shared, so a busy neighbour lowers the speed-up.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from concurrent.futures import Executor
from typing import Any

from vispos.studies.bench.common import machine_info
from vispos.studies.campaign.executors import open_executor
from vispos.studies.campaign.runner import (
    CampaignSpec,
    build_manifest,
    plan_tasks,
    read_scenario_text,
    run_task,
    sensor_module,
    setup_installations,
)
from vispos.studies.campaign.store import CampaignStore, dumps, record_key

__all__ = ["BENCH_POSES", "GOAL_SPEEDUP", "bench_campaign"]

BENCH_POSES = 4
TASKS_PER_POSE = 4
GOAL_SPEEDUP = 1.7
DEFAULT_TRIALS = {"overhead": 240, "landmark": 48}
MAX_WARM_ROUNDS = 10


def _warm_task(tasks: list[dict[str, Any]]) -> int:
    """Build this worker's testbed and run ``tasks`` (one trial per aid); returns the worker's pid."""
    for task in tasks:
        run_task(task)
    return os.getpid()


def _warm_up(ex: Executor, workers: int, tasks: list[dict[str, Any]]) -> None:
    """Run warm-up rounds (``workers`` warm-up calls at once) until ``workers`` distinct processes ran one."""
    warmed: set[int] = set()
    for _ in range(MAX_WARM_ROUNDS):
        futures = [ex.submit(_warm_task, tasks) for _ in range(workers)]
        warmed.update(f.result() for f in futures)
        if len(warmed) >= workers:
            return
    raise RuntimeError(f"bench campaign: only {len(warmed)} of {workers} workers warmed up")


def _timed(ex: Executor, tasks: list[dict[str, Any]]) -> tuple[float, list[str]]:
    t0 = time.perf_counter()
    futures = [ex.submit(run_task, task) for task in tasks]
    records = [r for f in futures for r in f.result()]
    wall = time.perf_counter() - t0
    return wall, [dumps(r) for r in sorted(records, key=record_key)]


def bench_campaign(
    scenario: str | None = None, sensor: str = "overhead", trials: int | None = None, repeats: int = 3, seed: int = 0
) -> dict[str, Any]:
    """Trials per second of a campaign on 1 and on 2 worker processes (module docstring)."""
    module = sensor_module(sensor)
    total = DEFAULT_TRIALS[sensor] if trials is None else int(trials)
    per_pose = max(total // BENCH_POSES, 1)
    chunk = max(per_pose // TASKS_PER_POSE, 1)
    if repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {repeats}")
    spec = CampaignSpec(sensor, scenario, poses=BENCH_POSES, trials=per_pose * repeats + 1, seed=seed, installations=0)
    source, text = read_scenario_text(scenario)
    manifest = build_manifest(spec, source, text, chunk)
    keys = {(0, int(e["pose"]), t) for e in manifest["poses"] for t in range(spec.trials)}
    store = CampaignStore(tempfile.mkdtemp(prefix="vispos-bench-campaign-"))
    setup_installations(manifest, source, text, store, "serial", None)

    def tasks_of(trials: range) -> list[dict[str, Any]]:
        return plan_tasks(manifest, source, text, {k for k in keys if k[2] not in trials}, chunk, store)

    first_of_aid = {str(e["aid"]): e for e in reversed(manifest["poses"])}
    warm = [{**tasks_of(range(1))[0], "entry": e, "trials": [spec.trials - 1]} for e in first_of_aid.values()]
    samples: dict[int, list[float]] = {1: [], 2: []}
    outputs: dict[int, list[str]] = {1: [], 2: []}
    load_before = os.getloadavg()
    with open_executor("process", 1) as one, open_executor("process", 2) as two:
        pools = {1: one, 2: two}
        for n, ex in pools.items():
            _warm_up(ex, n, warm)
        for r in range(repeats):
            tasks = tasks_of(range(r * per_pose, (r + 1) * per_pose))
            for n, ex in pools.items():
                wall, lines = _timed(ex, tasks)
                samples[n].append(BENCH_POSES * per_pose / wall)
                outputs[n] += lines
    load_after = os.getloadavg()
    tps1, tps2 = statistics.median(samples[1]), statistics.median(samples[2])
    speedup = tps2 / tps1
    return {
        "sensor": sensor,
        "scenario": source,
        "poses": BENCH_POSES,
        "trials_per_pose": per_pose,
        "trials": BENCH_POSES * per_pose,
        "chunk": chunk,
        "tasks": len(tasks),
        "repeats": repeats,
        "seed": seed,
        "trials_per_s_1": round(tps1, 3),
        "trials_per_s_2": round(tps2, 3),
        "speedup_2": round(speedup, 3),
        "samples_trials_per_s": {"1": [round(v, 3) for v in samples[1]], "2": [round(v, 3) for v in samples[2]]},
        "goal": {"speedup_2_min": GOAL_SPEEDUP, "met": bool(speedup >= GOAL_SPEEDUP)},
        "records_identical": outputs[1] == outputs[2],
        "default_chunk": module.DEFAULT_CHUNK,
        "loadavg_before": [round(v, 2) for v in load_before],
        "loadavg_after": [round(v, 2) for v in load_after],
        "machine": machine_info(),
        "method": "two spawn process pools (1 and 2 workers) side by side, warmed up, alternating timed runs, "
        "medians of trials/s (wall clock, first submit to last result)",
    }
