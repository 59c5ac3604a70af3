"""The campaign runner: nominal poses x independent trials of a sensor's real pipeline, on any executor (issue 5).

A campaign (:class:`CampaignSpec`) is a sensor ("overhead" or "landmark", :data:`SENSOR_MODULES`), a scenario
file, M nominal poses, N trials per pose and a root seed. The poses are designed once from
``SeedSequence(seed)`` (deterministic; the sensor module's ``design_poses``) and written to the manifest with
the parameters. Trial ``t`` of pose ``p`` draws everything random (pose jitter, prior, sensor noise,
illumination) from its own generator

    ``np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(p, t)))``  (:func:`trial_rng`)

so a record depends on (seed, p, t) only, never on the chunking, the executor or the order the trials ran in.
A task is one pose x a chunk of its trials; it carries plain data (the scenario's text, the pose entry, the
trial indices), and the worker process builds its PyBullet testbed once, lazily (:func:`worker_state`).

Records stream to ``trials.jsonl`` as tasks finish (:mod:`experiments.campaign.store`); ``resume`` runs only
the missing (pose, trial) keys; a broken process pool (a killed worker) is restarted for the missing trials up
to :data:`MAX_RESTARTS` times. At the end H2's :func:`experiments.campaign.analysis.summarise` (and, asked,
``fit_primary``) and :func:`experiments.figures.validation.campaign_figures` run, and the sorted records and
``summary.json`` are written atomically.
"""

from __future__ import annotations

import hashlib
import importlib
import multiprocessing
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, BrokenExecutor, Future, wait
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from tqdm import tqdm

from experiments.campaign.executors import check_spec, default_workers, open_executor
from experiments.campaign.store import CampaignStore, record_key
from experiments.progress import progress_enabled
from sim.scenario import Scenario, default_scenario_path, loads_scenario

__all__ = ["DEFAULT_POSES", "DEFAULT_SEED", "DEFAULT_TRIALS", "FORMAT", "RESUME_KEYS", "SENSOR_MODULES",
           "CampaignError", "CampaignSpec", "WorkerState", "build_manifest", "jitter_pose", "plan_tasks",
           "read_scenario_text", "run_campaign", "run_task", "sensor_module", "trial_rng", "worker_state"]

FORMAT = "vispos-campaign/1"
DEFAULT_POSES = 30
DEFAULT_TRIALS = 200
DEFAULT_SEED = 2005
MAX_RESTARTS = 3
SENSOR_MODULES = {"overhead": "experiments.campaign.overhead_trials",
                  "landmark": "experiments.campaign.landmark_trials"}
RESUME_KEYS = ("format", "sensor", "scenario_sha256", "n_poses", "n_trials", "seed", "version", "jitter", "poses")
"""Manifest keys that must match for ``--resume`` (the chunk and the executor may change: they do not
change the records)."""


class CampaignError(RuntimeError):
    """A campaign could not complete (e.g. its worker pool kept breaking); what was written is kept."""


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign measures: ``sensor``, scenario file (None: the embedded default), ``poses`` nominal
    poses (M), ``trials`` per pose (N) and the root ``seed``."""

    sensor: str
    scenario: str | Path | None = None
    poses: int = DEFAULT_POSES
    trials: int = DEFAULT_TRIALS
    seed: int = DEFAULT_SEED

    def __post_init__(self) -> None:
        sensor_module(self.sensor)
        for name in ("poses", "trials"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(self, name)}")
        if int(self.seed) < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")


def sensor_module(sensor: str) -> ModuleType:
    """The trial module of ``sensor`` (``design_poses``, ``run_trial``, ``parameters``, ``DEFAULT_CHUNK``,
    ``JITTER``); KeyError naming the known sensors otherwise."""
    if sensor not in SENSOR_MODULES:
        raise KeyError(f"unknown sensor {sensor!r}; use one of {', '.join(SENSOR_MODULES)}")
    return importlib.import_module(SENSOR_MODULES[sensor])


def trial_rng(seed: int, pose: int, trial: int) -> np.random.Generator:
    """The generator of trial ``trial`` of pose ``pose``: ``SeedSequence(seed, spawn_key=(pose, trial))``."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(pose), int(trial))))


def jitter_pose(nominal: Sequence[float], rng: np.random.Generator, xy_m: float, theta_rad: float) -> np.ndarray:
    """A trial's true pose: ``nominal`` plus uniform jitter in +-``xy_m`` (x, y) and +-``theta_rad`` (heading),
    drawn first from the trial's generator."""
    d = rng.uniform(-1.0, 1.0, 3) * np.array([xy_m, xy_m, theta_rad])
    return np.asarray(nominal, dtype=float) + d


# ------------------------------------------------------------------------------------------ workers
@dataclass
class WorkerState:
    """A worker process's testbed of one scenario, with a cache for per-sensor objects (calibrations...)."""

    scenario: Scenario
    testbed: Any
    cache: dict[str, Any] = field(default_factory=dict)

    def cached(self, key: str, factory: Callable[[], Any]) -> Any:
        """``cache[key]``, made by ``factory()`` the first time."""
        if key not in self.cache:
            self.cache[key] = factory()
        return self.cache[key]


_STATES: dict[tuple[str, str], WorkerState] = {}


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def worker_state(source: str, text: str) -> WorkerState:
    """This process's :class:`WorkerState` for the scenario ``text`` (from file ``source``), created on first
    use (one PyBullet testbed per process and scenario; keyed by the path and the text's sha256). In a worker
    process (not the main one) OpenCV is limited to one thread: the parallelism is the processes'."""
    key = (source, _sha256(text))
    if key not in _STATES:
        from sim.testbed import Testbed

        if multiprocessing.parent_process() is not None:
            import cv2

            cv2.setNumThreads(1)
        scenario = loads_scenario(text, source)
        _STATES[key] = WorkerState(scenario, Testbed(scenario))
    return _STATES[key]


def run_task(task: dict[str, Any]) -> list[dict[str, Any]]:
    """Worker entry point: the records of the trials ``task["trials"]`` of the pose ``task["entry"]``."""
    state = worker_state(task["scenario"], task["scenario_text"])
    module = sensor_module(task["sensor"])
    return [module.run_trial(state, task["entry"], trial, task["seed"]) for trial in task["trials"]]


# ------------------------------------------------------------------------------------------ planning
def read_scenario_text(path: str | Path | None) -> tuple[str, str]:
    """(source path, text) of a scenario file (the embedded default when None)."""
    source = Path(default_scenario_path() if path is None else path)
    raw = source.read_bytes()
    try:
        return str(source), raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{source}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None


def build_manifest(spec: CampaignSpec, source: str, text: str, chunk: int) -> dict[str, Any]:
    """The manifest of ``spec`` on the scenario ``text``: parameters and the designed nominal poses."""
    from experiments.cli import version

    module = sensor_module(spec.sensor)
    scenario = loads_scenario(text, source)
    poses = module.design_poses(scenario, int(spec.poses), np.random.default_rng(np.random.SeedSequence(spec.seed)))
    per_aid: dict[str, int] = {}
    for entry in poses:
        per_aid[str(entry["aid"])] = per_aid.get(str(entry["aid"]), 0) + 1
    return {
        "format": FORMAT, "sensor": spec.sensor, "scenario": source, "scenario_name": scenario.name,
        "scenario_sha256": _sha256(text), "n_poses": int(spec.poses), "n_trials": int(spec.trials),
        "seed": int(spec.seed), "chunk": int(chunk), "version": version(), "robot": scenario.robot().name,
        "seed_rule": "trial t of pose p: np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(p, t))); "
                     "poses designed from np.random.SeedSequence(seed)",
        "jitter": module.JITTER, **module.parameters(scenario), "poses_per_aid": per_aid, "poses": poses,
    }


def plan_tasks(manifest: dict[str, Any], source: str, text: str, done: set[tuple[int, int]], chunk: int
               ) -> list[dict[str, Any]]:
    """Tasks for the trials not in ``done``: per pose, its missing trials in chunks of ``chunk``."""
    tasks = []
    for entry in manifest["poses"]:
        missing = [t for t in range(int(manifest["n_trials"])) if (int(entry["pose"]), t) not in done]
        for i in range(0, len(missing), chunk):
            tasks.append({"sensor": manifest["sensor"], "scenario": source, "scenario_text": text,
                          "seed": int(manifest["seed"]), "entry": entry, "trials": missing[i:i + chunk]})
    return tasks


def _check_resume(old: dict[str, Any], new: dict[str, Any], where: Path) -> None:
    for key in RESUME_KEYS:
        if old.get(key) != new.get(key):
            if key == "poses":
                raise ValueError(f"{where}: cannot resume: the nominal poses differ from those this version "
                                 "designs for the same parameters (key 'poses')")
            raise ValueError(f"{where}: cannot resume: {key!r} is {old.get(key)!r} there but {new.get(key)!r} "
                             "for this run; give the campaign's parameters, or start over with --force")


# ------------------------------------------------------------------------------------------ execution
def _bar(total: int, initial: int, sensor: str) -> tqdm:
    return tqdm(total=total, initial=initial, desc=f"validate {sensor}", unit="trial", file=sys.stderr,
                disable=not progress_enabled(), dynamic_ncols=True, smoothing=0.05)


def _stream(tasks: Sequence[dict[str, Any]], executor: str, workers: int | None, store: CampaignStore,
            bar: tqdm) -> None:
    """Run ``tasks`` on a fresh executor, at most a few per worker in flight, appending each task's records
    as it finishes. On Ctrl-C the finished-but-unwritten results are written and the rest cancelled."""
    window = 4 * (default_workers() if workers is None else int(workers))
    todo = iter(tasks)
    with open_executor(executor, workers) as ex, store.open_records() as fh:
        inflight: set[Future] = set()

        def fill() -> None:
            while len(inflight) < window:
                task = next(todo, None)
                if task is None:
                    return
                inflight.add(ex.submit(run_task, task))

        def write(fut: Future) -> None:
            records = fut.result()
            store.append(fh, records)
            bar.update(len(records))

        try:
            fill()
            while inflight:
                finished, inflight = wait(inflight, return_when=FIRST_COMPLETED)
                for fut in finished:
                    write(fut)
                fill()
        except KeyboardInterrupt:
            for fut in list(inflight):
                if fut.done() and not fut.cancelled() and fut.exception() is None:
                    write(fut)
                else:
                    fut.cancel()
            raise


def _execute(manifest: dict[str, Any], source: str, text: str, store: CampaignStore, executor: str,
             workers: int | None, chunk: int) -> int:
    """Run every missing trial; returns how many ran. Restarts a broken pool for what is still missing."""
    total = int(manifest["n_poses"]) * int(manifest["n_trials"])
    done = {record_key(r) for r in store.read_records(repair=True)}
    start = len(done)
    bar = _bar(total, start, manifest["sensor"])
    try:
        for attempt in range(MAX_RESTARTS + 1):
            tasks = plan_tasks(manifest, source, text, done, chunk)
            if not tasks:
                break
            try:
                _stream(tasks, executor, workers, store, bar)
            except BrokenExecutor as exc:
                if attempt == MAX_RESTARTS:
                    raise CampaignError(f"the {executor} executor broke {attempt + 1} times ({exc}); the finished "
                                        f"trials are in {store.trials_path}: resume with --resume") from exc
                print(f"warning: the {executor} executor broke ({exc}); restarting it for the missing trials",
                      file=sys.stderr)
            done = {record_key(r) for r in store.read_records()}
    finally:
        bar.close()
    return len({record_key(r) for r in store.read_records()}) - start


# ------------------------------------------------------------------------------------------ analysis
def _h2(module: str, name: str) -> Callable[..., Any] | None:
    """H2's analysis function ``module.name``, or None while that module does not exist."""
    try:
        return getattr(importlib.import_module(module), name)
    except ModuleNotFoundError as exc:
        if exc.name != module:
            raise
        return None


def _analyse(records: list[dict[str, Any]], manifest: dict[str, Any], executor: str, fit: bool
             ) -> tuple[dict[str, Any], dict[str, Any] | None]:
    summarise = _h2("experiments.campaign.analysis", "summarise")
    if summarise is None:
        print("warning: experiments.campaign.analysis is not available: summary.json holds the run only",
              file=sys.stderr)
        return {"sensor": manifest["sensor"], "executor": executor, "analysis": None}, None
    summary = summarise(records, manifest, executor=executor)
    primary = None
    if fit:
        fit_primary = _h2("experiments.campaign.analysis", "fit_primary")
        if fit_primary is None:
            raise CampaignError("--fit-primary: experiments.campaign.analysis has no fit_primary")
        primary = fit_primary(records, manifest)
        summary["primary_fit"] = primary
    return summary, primary


def _figures(summary: dict[str, Any], records: list[dict[str, Any]], manifest: dict[str, Any], out: Path
             ) -> list[str]:
    campaign_figures = _h2("experiments.figures.validation", "campaign_figures")
    if campaign_figures is None or summary.get("analysis", True) is None:
        return []
    return [str(Path(p)) for p in campaign_figures(summary, records, manifest, out)]


def run_campaign(spec: CampaignSpec, out_dir: str | Path, executor: str = "process", workers: int | None = None,
                 resume: bool = False, chunk: int | None = None, *, force: bool = False, fit_primary: bool = False,
                 analyse: bool = True) -> dict[str, Any]:
    """Run (or, with ``resume``, finish) the campaign ``spec`` into ``out_dir``; returns the summary.

    ``executor`` / ``workers``: :func:`experiments.campaign.executors.open_executor`; ``chunk``: trials per
    task (default: the sensor's ``DEFAULT_CHUNK``, tasks of ~1-3 s here). Without ``resume``, a folder that
    already holds a campaign is refused unless ``force`` (which replaces its campaign files only). With
    ``resume`` the manifest must match on :data:`RESUME_KEYS` (ValueError naming the key). ``analyse`` False
    skips H2's analysis and figures (the summary then holds the run only); ``fit_primary`` also fits the primary
    uncertainty (H2's ``fit_primary``; written to ``primary_fit.json`` and under ``summary["primary_fit"]``).
    Ctrl-C raises KeyboardInterrupt after the finished trials are written."""
    check_spec(executor, workers)
    module = sensor_module(spec.sensor)
    chunk = int(module.DEFAULT_CHUNK if chunk is None else chunk)
    if chunk < 1:
        raise ValueError(f"--chunk must be >= 1, got {chunk}")
    store = CampaignStore(out_dir)
    source, text = read_scenario_text(spec.scenario)
    manifest = build_manifest(spec, source, text, chunk)
    if resume:
        if not store.has_manifest():
            raise ValueError(f"{store.manifest_path}: no campaign to resume here (no manifest)")
        old = store.read_manifest()
        _check_resume(old, manifest, store.manifest_path)
        manifest = {**old, "chunk": chunk}
    elif (store.has_manifest() or store.trials_path.exists()) and not force:
        raise ValueError(f"{store.dir}: already holds a campaign; use --resume to finish it or --force to start over")
    else:
        store.start(manifest)
    t0 = time.perf_counter()
    ran = _execute(manifest, source, text, store, executor, workers, chunk)
    wall_s = time.perf_counter() - t0
    records = store.read_records()
    expected = int(manifest["n_poses"]) * int(manifest["n_trials"])
    if len(records) != expected:
        raise CampaignError(f"{store.trials_path}: {len(records)} of {expected} trials after the run")
    if analyse:
        summary, primary = _analyse(records, manifest, executor, fit_primary)
    else:
        summary, primary = {"sensor": manifest["sensor"], "executor": executor, "analysis": None}, None
    n_workers = 1 if executor == "serial" else (default_workers() if workers is None else int(workers))
    summary["run"] = {"executor": executor, "workers": n_workers, "chunk": chunk, "resumed": bool(resume),
                      "trials": expected, "trials_run": ran, "wall_s": round(wall_s, 3),
                      "trials_per_s": round(ran / wall_s, 3) if ran and wall_s > 0 else None}
    summary["figures"] = _figures(summary, records, manifest, store.dir) if analyse else []
    store.finish(records, summary, {store.primary_fit_path: primary} if primary is not None else None)
    return summary
