"""The campaign runner: installations x nominal poses x independent trials of a sensor's real pipeline, on any
executor (``docs/error-model.md``).

A campaign (:class:`CampaignSpec`) is a sensor ("overhead" or "landmark", :data:`SENSOR_MODULES`), a scenario
file, K installations, M nominal poses, N trials per pose and a root seed (plus, for the overhead cameras, the
calibration workflow, and for the landmarks the pose estimator). Installation k is the true world
:func:`sim.scenario.installation.draw_installation` draws from the scenario's tolerances with (seed, k); K = 0
runs the nominal world itself (the design built exactly). The poses are designed once on the nominal scenario
from ``SeedSequence(seed)`` (the sensor module's ``design_poses``) and are the same in every installation.
Before the trials, the sensor module's setup tasks run (the overhead cameras are calibrated in each installation
by the real calibration pipeline on its own rendered patterns, starting from the nominal design); their results
are stored in the campaign folder (``installations/<k>/``) and handed to the trials. Trial t of pose p in
installation k draws everything random (pose jitter, prior, sensor noise, illumination) from

    ``np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(k, p, t)))``  (:func:`trial_rng`)

so a record depends on (seed, k, p, t) only, never on the chunking, the executor or the order the trials ran in.
A task is one installation x pose x a chunk of its trials; it carries plain data (the scenario's text, the
installation index, the pose entry, the trial indices, the setup results it needs), and the worker process builds
the installation's PyBullet testbed once, lazily (:func:`worker_state`; tasks are ordered by installation).

Records stream to ``trials.jsonl`` as tasks finish (:mod:`vispos.studies.campaign.store`); ``resume`` runs only
the missing (installation, pose, trial) keys; a broken process pool (a killed worker) is restarted for the
missing trials up to :data:`MAX_RESTARTS` times. At the end :func:`vispos.studies.campaign.levels.level_summary`
(the two-level statistics against the reported and the predicted covariances), the paper's model's variance
factors, accuracy by band (:mod:`vispos.studies.campaign.accuracy`), the linearisation check
(:mod:`vispos.studies.campaign.linearisation`; and, asked, :func:`vispos.studies.campaign.analysis.fit_primary`) and
run, the figures asked for (``figures``) are drawn, and the sorted records and ``summary.json`` are
written atomically.
"""

from __future__ import annotations

import hashlib
import importlib
import multiprocessing
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, BrokenExecutor, Future, as_completed, wait
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from sim.scenario import Scenario, default_scenario_path, loads_scenario
from sim.scenario.installation import Installation, draw_installation, nominal_installation
from uncertainty.overhead_errors import WORKFLOWS
from vision.jsonable import jsonable
from vision.landmark.detect import ESTIMATORS
from vispos import version
from vispos.progress import Progress, progress_bar
from vispos.studies.campaign.accuracy import accuracy, detection_by_band
from vispos.studies.campaign.analysis import fit_primary
from vispos.studies.campaign.draws import installation_draws
from vispos.studies.campaign.executors import DASK_PREFIX, check_spec, default_workers, open_executor
from vispos.studies.campaign.levels import level_summary, variance_factors
from vispos.studies.campaign.linearisation import linearisation
from vispos.studies.campaign.margins import fix_margins
from vispos.studies.campaign.record import TrialRecord
from vispos.studies.campaign.record import from_json as trial_records
from vispos.studies.campaign.store import CampaignStore, record_key

__all__ = [
    "DEFAULT_INSTALLATIONS",
    "DEFAULT_POSES",
    "DEFAULT_SEED",
    "DEFAULT_TRIALS",
    "FORMAT",
    "RESUME_KEYS",
    "SENSOR_MODULES",
    "CampaignError",
    "CampaignSpec",
    "WorkerState",
    "build_manifest",
    "installation_of",
    "jitter_pose",
    "plan_tasks",
    "read_scenario_text",
    "run_campaign",
    "run_setup",
    "run_task",
    "sensor_module",
    "trial_rng",
    "worker_state",
]

FORMAT = "vispos-campaign/2"
DEFAULT_POSES = 30
DEFAULT_TRIALS = 50
DEFAULT_INSTALLATIONS = 10
DEFAULT_SEED = 2005
MAX_RESTARTS = 3
SENSOR_MODULES = {
    "overhead": "vispos.studies.campaign.overhead_trials",
    "landmark": "vispos.studies.campaign.landmark_trials",
}
RESUME_KEYS = (
    "format",
    "sensor",
    "scenario_sha256",
    "n_installations",
    "n_poses",
    "n_trials",
    "seed",
    "version",
    "jitter",
    "calibration",
    "estimator",
    "poses",
)
"""Manifest keys that must match for ``--resume`` (the chunk and the executor may change: they do not
change the records)."""


class CampaignError(RuntimeError):
    """A campaign could not complete (e.g. its worker pool kept breaking); what was written is kept."""


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign measures: ``sensor``, scenario file (None: the embedded default), ``installations`` (K;
    0: the nominal world), ``poses`` nominal poses (M), ``trials`` per pose (N), the root ``seed``, the overhead
    cameras' ``calibration`` workflow and the landmark pose ``estimator``."""

    sensor: str
    scenario: str | Path | None = None
    poses: int = DEFAULT_POSES
    trials: int = DEFAULT_TRIALS
    seed: int = DEFAULT_SEED
    installations: int = DEFAULT_INSTALLATIONS
    calibration: str = "in_place"
    estimator: str = "sheet"

    def __post_init__(self) -> None:
        sensor_module(self.sensor)
        for name in ("poses", "trials"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"--{name} must be >= 1, got {getattr(self, name)}")
        if int(self.installations) < 0:
            raise ValueError(f"--installations must be >= 0 (0: the nominal world), got {self.installations}")
        if int(self.seed) < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")
        if self.calibration not in WORKFLOWS:
            raise ValueError(f"--calibration must be one of {', '.join(WORKFLOWS)}, got {self.calibration!r}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"--estimator must be one of {', '.join(ESTIMATORS)}, got {self.estimator!r}")

    @property
    def installation_indices(self) -> list[int | None]:
        """The installations run: 0..K-1, or [None] (the nominal world) for K = 0."""
        return [None] if int(self.installations) == 0 else list(range(int(self.installations)))


def sensor_module(sensor: str) -> ModuleType:
    """The trial module of ``sensor`` (``design_poses``, ``parameters``, ``setup_context``, ``setup_tasks``,
    ``run_setup``, ``trial_context``, ``run_trial``, ``DEFAULT_CHUNK``, ``JITTER``); KeyError naming the known
    sensors otherwise."""
    if sensor not in SENSOR_MODULES:
        raise KeyError(f"unknown sensor {sensor!r}; use one of {', '.join(SENSOR_MODULES)}")
    return importlib.import_module(SENSOR_MODULES[sensor])


def trial_rng(seed: int, installation: int | None, pose: int, trial: int) -> np.random.Generator:
    """The generator of trial ``trial`` of pose ``pose`` in ``installation`` (None: the nominal world, key 0 too;
    a campaign runs one or the other): ``SeedSequence(seed, spawn_key=(installation, pose, trial))``."""
    k = 0 if installation is None else int(installation)
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(k, int(pose), int(trial))))


def jitter_pose(nominal: Sequence[float], rng: np.random.Generator, xy_m: float, theta_rad: float) -> np.ndarray:
    """A trial's true pose: ``nominal`` plus uniform jitter in +-``xy_m`` (x, y) and +-``theta_rad`` (heading),
    drawn first from the trial's generator."""
    d = rng.uniform(-1.0, 1.0, 3) * np.array([xy_m, xy_m, theta_rad])
    return np.asarray(nominal, dtype=float) + d


# ------------------------------------------------------------------------------------------ workers
@dataclass
class WorkerState:
    """A worker process's view of one installation: the ``nominal`` scenario (what the pipelines are told), the
    installation (its ``truth``, which the ``testbed`` renders), and a cache for per-sensor objects
    (calibrations, detectors...)."""

    nominal: Scenario
    installation: Installation
    testbed: Any
    cache: dict[str, Any] = field(default_factory=dict)

    @property
    def index(self) -> int | None:
        """The installation's index (None: the nominal world)."""
        return self.installation.index

    def cached(self, key: str, factory: Callable[[], Any]) -> Any:
        """``cache[key]``, made by ``factory()`` the first time."""
        if key not in self.cache:
            self.cache[key] = factory()
        return self.cache[key]


_STATE: dict[tuple[str, str, int, int | None], WorkerState] = {}


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def installation_of(scenario: Scenario, seed: int, index: int | None) -> Installation:
    """Installation ``index`` of ``seed`` (:func:`sim.scenario.installation.draw_installation`), or the nominal
    world for None."""
    return nominal_installation(scenario) if index is None else draw_installation(scenario, int(seed), int(index))


def worker_state(source: str, text: str, seed: int, index: int | None) -> WorkerState:
    """This process's :class:`WorkerState` of installation ``index`` of the scenario ``text`` (from file
    ``source``), created on first use. A process keeps one installation's PyBullet testbed at a time (the tasks
    come ordered by installation); in a worker process (not the main one) OpenCV is limited to one thread: the
    parallelism is the processes'."""
    key = (source, _sha256(text), int(seed), index)
    if key not in _STATE:
        from sim.testbed import Testbed

        if multiprocessing.parent_process() is not None:
            import cv2

            cv2.setNumThreads(1)
        for old in list(_STATE.values()):
            old.testbed.close()
        _STATE.clear()
        nominal = loads_scenario(text, source)
        inst = installation_of(nominal, seed, index)
        _STATE[key] = WorkerState(nominal, inst, Testbed(inst.truth))
    return _STATE[key]


def run_task(task: dict[str, Any]) -> list[dict[str, Any]]:
    """Worker entry point: the records (JSON form) of the trials ``task["trials"]`` of the pose ``task["entry"]``
    in installation ``task["installation"]``."""
    state = worker_state(task["scenario"], task["scenario_text"], task["seed"], task["installation"])
    module = sensor_module(task["sensor"])
    trials = task["trials"]
    return [module.run_trial(state, task["entry"], t, task["seed"], task["context"]).to_json() for t in trials]


def run_setup(task: dict[str, Any]) -> dict[str, Any]:
    """Worker entry point of a setup task (e.g. one camera's calibration in one installation): the sensor
    module's ``run_setup`` in that installation's state; returns its JSON-ready result."""
    state = worker_state(task["scenario"], task["scenario_text"], task["seed"], task["installation"])
    return sensor_module(task["sensor"]).run_setup(state, task["setup"], task["manifest_context"])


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
    """The manifest of ``spec`` on the scenario ``text``: parameters, the installations' deviations and the
    designed nominal poses."""

    module = sensor_module(spec.sensor)
    scenario = loads_scenario(text, source)
    poses = module.design_poses(scenario, int(spec.poses), np.random.default_rng(np.random.SeedSequence(spec.seed)))
    installations = [installation_of(scenario, spec.seed, k).to_dict() for k in spec.installation_indices]
    per_aid: dict[str, int] = {}
    for entry in poses:
        per_aid[str(entry["aid"])] = per_aid.get(str(entry["aid"]), 0) + 1
    return {
        "format": FORMAT,
        "sensor": spec.sensor,
        "scenario": source,
        "scenario_name": scenario.name,
        "scenario_sha256": _sha256(text),
        "n_installations": int(spec.installations),
        "n_poses": int(spec.poses),
        "n_trials": int(spec.trials),
        "seed": int(spec.seed),
        "chunk": int(chunk),
        "version": version(),
        "robot": scenario.robot().name,
        "calibration": spec.calibration,
        "estimator": spec.estimator,
        "seed_rule": "trial t of pose p in installation k: np.random.default_rng(np.random.SeedSequence(seed, "
        "spawn_key=(k, p, t))) (k = 0 for the nominal world); poses designed from "
        "np.random.SeedSequence(seed); installations drawn by sim.scenario.installation",
        "jitter": module.JITTER,
        **module.parameters(scenario, spec),
        "poses_per_aid": per_aid,
        "installations": installations,
        "poses": poses,
    }


def _indices(manifest: dict[str, Any]) -> list[int | None]:
    K = int(manifest.get("n_installations", 0))
    return [None] if K == 0 else list(range(K))


def plan_tasks(
    manifest: dict[str, Any], source: str, text: str, done: set[tuple[int, int, int]], chunk: int, store: CampaignStore
) -> list[dict[str, Any]]:
    """Tasks for the trials not in ``done``, ordered by installation: per installation and pose, its missing
    trials in chunks of ``chunk``, with the setup results the sensor module hands them (``context``)."""
    module = sensor_module(manifest["sensor"])
    tasks = []
    for k in _indices(manifest):
        key = 0 if k is None else k
        for entry in manifest["poses"]:
            missing = [t for t in range(int(manifest["n_trials"])) if (key, int(entry["pose"]), t) not in done]
            if not missing:
                continue
            context = module.trial_context(manifest, entry, store.setup_results(key))
            for i in range(0, len(missing), chunk):
                tasks.append(
                    {
                        "sensor": manifest["sensor"],
                        "scenario": source,
                        "scenario_text": text,
                        "seed": int(manifest["seed"]),
                        "installation": k,
                        "entry": entry,
                        "trials": missing[i : i + chunk],
                        "context": context,
                    }
                )
    return tasks


def setup_installations(
    manifest: dict[str, Any], source: str, text: str, store: CampaignStore, executor: str, workers: int | None
) -> None:
    """Run the sensor module's setup tasks that have no stored result yet (e.g. the calibrations of each
    installation's cameras), on the executor, storing each result as it arrives."""
    module = sensor_module(manifest["sensor"])
    context = module.setup_context(manifest)
    todo = []
    for k in _indices(manifest):
        key = 0 if k is None else k
        have = store.setup_results(key)
        for setup in module.setup_tasks(manifest):
            if setup["name"] not in have:
                todo.append(
                    {
                        "sensor": manifest["sensor"],
                        "scenario": source,
                        "scenario_text": text,
                        "seed": int(manifest["seed"]),
                        "installation": k,
                        "setup": setup,
                        "manifest_context": context,
                        "key": key,
                    }
                )
    if not todo:
        return
    bar = progress_bar(len(todo), f"setup {manifest['sensor']}", "task")
    try:
        with open_executor(executor, workers) as ex:
            futures = {ex.submit(run_setup, t): t for t in todo}
            for fut in as_completed(futures):
                t = futures[fut]
                store.write_setup_result(t["key"], t["setup"]["name"], fut.result())
                bar.update(1)
    finally:
        bar.close()


def _check_resume(old: dict[str, Any], new: dict[str, Any], where: Path) -> None:
    for key in RESUME_KEYS:
        if old.get(key) != new.get(key):
            if key == "poses":
                raise ValueError(
                    f"{where}: cannot resume: the nominal poses differ from those this version "
                    "designs for the same parameters (key 'poses')"
                )
            raise ValueError(
                f"{where}: cannot resume: {key!r} is {old.get(key)!r} there but {new.get(key)!r} "
                "for this run; give the campaign's parameters, or start over with --force"
            )


# ------------------------------------------------------------------------------------------ execution
def _stream(
    tasks: Sequence[dict[str, Any]], executor: str, workers: int | None, store: CampaignStore, bar: Progress
) -> None:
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


def _execute(
    manifest: dict[str, Any],
    source: str,
    text: str,
    store: CampaignStore,
    executor: str,
    workers: int | None,
    chunk: int,
) -> int:
    """Run every missing trial; returns how many ran. Restarts a broken pool for what is still missing."""
    total = _expected(manifest)
    done = {record_key(r) for r in store.read_records(repair=True)}
    start = len(done)
    bar = progress_bar(total, f"validate {manifest['sensor']}", "trial", initial=start, smoothing=0.05)
    try:
        for attempt in range(MAX_RESTARTS + 1):
            tasks = plan_tasks(manifest, source, text, done, chunk, store)
            if not tasks:
                break
            try:
                _stream(tasks, executor, workers, store, bar)
            except BrokenExecutor as exc:
                if attempt == MAX_RESTARTS:
                    raise CampaignError(
                        f"the {executor} executor broke {attempt + 1} times ({exc}); the finished "
                        f"trials are in {store.trials_path}: resume with --resume"
                    ) from exc
                print(
                    f"warning: the {executor} executor broke ({exc}); restarting it for the missing trials",
                    file=sys.stderr,
                )
            done = {record_key(r) for r in store.read_records()}
    finally:
        bar.close()
    return len({record_key(r) for r in store.read_records()}) - start


# ------------------------------------------------------------------------------------------ analysis
def _expected(manifest: dict[str, Any]) -> int:
    return len(_indices(manifest)) * int(manifest["n_poses"]) * int(manifest["n_trials"])


def _analyse(
    records: Sequence[TrialRecord],
    manifest: dict[str, Any],
    executor: str,
    fit: bool,
    store: CampaignStore,
    scenario: Scenario,
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    levels = level_summary(records, "reported")
    first = min(r.installation for r in records)
    summary: dict[str, Any] = {
        "sensor": manifest["sensor"],
        "executor": executor,
        "installations": int(manifest["n_installations"]),
        "calibration": manifest.get("calibration"),
        "estimator": manifest.get("estimator"),
        "consistent_fraction": levels["frame"]["consistent_fraction"],
        "levels": {k: levels[k] for k in ("frame", "systematic", "total")},
        "predicted_levels": {k: v for k, v in level_summary(records, "predicted").items() if k != "groups"},
        "paper_model": variance_factors(records, "pred_cov"),
        "detection_rate": levels["detected"] / max(levels["fixes"], 1),
        "outliers": levels["outliers"],
        "accuracy": accuracy(records, manifest),
        "detection": detection_by_band(records, manifest),
        "linearisation": linearisation(records, manifest, store.setup_results(first)),
        "installation_draws": installation_draws(
            scenario, int(manifest["seed"]), _indices(manifest), sensor_module(manifest["sensor"]).TOLERANCE_TABLES
        ),
        "fix_margins": fix_margins(records),
        "groups": levels["groups"],
    }
    primary = None
    if fit:
        primary = fit_primary(records, manifest)
        summary["primary_fit"] = primary
    return jsonable(summary), primary


CampaignFigures = Callable[[dict[str, Any], Sequence[TrialRecord], dict[str, Any], Path], Sequence[str | Path]]
"""Draws a campaign's figures into its folder from (summary, records, manifest, folder); returns their paths
(:func:`vispos.report.campaign.campaign_figures`)."""


def run_campaign(
    spec: CampaignSpec,
    out_dir: str | Path,
    executor: str = "process",
    workers: int | None = None,
    resume: bool = False,
    chunk: int | None = None,
    *,
    force: bool = False,
    fit_primary: bool = False,
    analyse: bool = True,
    figures: CampaignFigures | None = None,
) -> dict[str, Any]:
    """Run (or, with ``resume``, finish) the campaign ``spec`` into ``out_dir``; returns the summary.

    ``executor`` / ``workers``: :func:`vispos.studies.campaign.executors.open_executor`; ``chunk``: trials per
    task (default: the sensor's ``DEFAULT_CHUNK``, tasks of ~1-3 s here). Without ``resume``, a folder that
    already holds a campaign is refused unless ``force`` (which replaces its campaign files only). With
    ``resume`` the manifest must match on :data:`RESUME_KEYS` (ValueError naming the key). ``analyse`` False
    skips the analysis and figures (the summary then holds the run only); ``figures`` draws the figures of an
    analysed campaign before its files are finished (none without it); ``fit_primary`` also fits the paper's
    primary uncertainty (:func:`vispos.studies.campaign.analysis.fit_primary`; written to ``primary_fit.json`` and
    under ``summary["primary_fit"]``). Ctrl-C raises KeyboardInterrupt after the finished trials are written."""
    check_spec(executor, workers)
    module = sensor_module(spec.sensor)
    chunk = int(module.DEFAULT_CHUNK if chunk is None else chunk)
    if chunk < 1:
        raise ValueError(f"--chunk must be >= 1, got {chunk}")
    store = CampaignStore(out_dir)
    with store.lock():  # a second run in this folder is refused, before it could touch its files
        source, text = read_scenario_text(spec.scenario)
        manifest = build_manifest(spec, source, text, chunk)
        if resume:
            if not store.has_manifest():
                raise ValueError(f"{store.manifest_path}: no campaign to resume here (no manifest)")
            old = store.read_manifest()
            _check_resume(old, manifest, store.manifest_path)
            manifest = {**old, "chunk": chunk}
        elif (store.has_manifest() or store.trials_path.exists()) and not force:
            raise ValueError(
                f"{store.dir}: already holds a campaign; use --resume to finish it or --force to start over"
            )
        else:
            store.start(manifest)
        t0 = time.perf_counter()
        setup_installations(manifest, source, text, store, executor, workers)
        setup_s = time.perf_counter() - t0
        ran = _execute(manifest, source, text, store, executor, workers, chunk)
        wall_s = time.perf_counter() - t0
        records = store.read_records()
        expected = _expected(manifest)
        if len(records) != expected:
            raise CampaignError(f"{store.trials_path}: {len(records)} of {expected} trials after the run")
        trials = trial_records(records) if analyse else []
        if analyse:
            summary, primary = _analyse(trials, manifest, executor, fit_primary, store, loads_scenario(text, source))
        else:
            summary, primary = {"sensor": manifest["sensor"], "executor": executor, "analysis": None}, None
        # a running Dask scheduler's cluster decides its workers (None: not known here)
        n_workers = (
            1
            if executor == "serial"
            else None
            if executor.startswith(DASK_PREFIX)
            else default_workers()
            if workers is None
            else int(workers)
        )
        trials_s = wall_s - setup_s
        summary["run"] = {
            "executor": executor,
            "workers": n_workers,
            "chunk": chunk,
            "resumed": bool(resume),
            "trials": expected,
            "trials_run": ran,
            "wall_s": round(wall_s, 3),
            "setup_s": round(setup_s, 3),
            "trials_per_s": round(ran / trials_s, 3) if ran and trials_s > 0 else None,
        }
        drawn = figures(summary, trials, manifest, store.dir) if analyse and figures is not None else []
        summary["figures"] = [str(Path(f)) for f in drawn]
        store.finish(records, summary, {store.primary_fit_path: primary} if primary is not None else None)
        return summary
