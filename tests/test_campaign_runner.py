"""The campaign runner (vispos.studies.campaign): identical records on every executor and chunking, streaming
records that survive a SIGKILL, a Ctrl-C and a killed worker and resume to the same final result, the torn-line
rule, refused resumes, executor specs.

Small overhead campaigns of the default scenario (2 poses, fixed seed, the nominal world; analysis off where run
in-process). The tests that kill or interrupt a campaign wait for records on disk, with deadlines scaled to the
rate at which this machine ran the reference campaign (slow under load, never a fixed wall-clock window).
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

from vispos import cli
from vispos.studies.campaign.executors import open_executor
from vispos.studies.campaign.runner import CampaignSpec, run_campaign
from vispos.studies.campaign.store import TRIALS, CampaignStore

SMALL = CampaignSpec("overhead", poses=2, trials=3, seed=7, installations=0)
LONG = CampaignSpec("overhead", poses=2, trials=30, seed=7, installations=0)
RECORD_KEYS = {
    "installation",
    "pose",
    "trial",
    "seed",
    "sensor",
    "aid",
    "truth",
    "detected",
    "reason",
    "estimate",
    "error",
    "cov",
    "cov_frame",
    "cov_sys",
    "pred_frame",
    "pred_sys",
    "pred_cov",
    "features",
    "flags",
}
REPO = Path(__file__).resolve().parent.parent
STARTUP_S = 120.0
"""Allowance for starting a campaign process (imports, testbed, calibrations) on a loaded machine."""
SLACK = 20.0
"""Deadlines allow this many times the measured per-trial time."""


class Reference(NamedTuple):
    """The uninterrupted serial run of LONG: its records and its measured seconds per trial."""

    lines: list[bytes]
    trial_s: float

    def deadline(self, trials: int) -> float:
        """Seconds to allow for ``trials`` trials in a fresh campaign process (generous: a wait on a condition)."""
        return STARTUP_S + SLACK * trials * self.trial_s


def _lines(folder: Path) -> list[bytes]:
    return (folder / TRIALS).read_bytes().splitlines()


@pytest.fixture(scope="module")
def small_ref(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("small_serial")
    run_campaign(SMALL, out, executor="serial", chunk=1, analyse=False)
    return out


@pytest.fixture(scope="module")
def long_ref(tmp_path_factory: pytest.TempPathFactory) -> Reference:
    out = tmp_path_factory.mktemp("long_serial")
    t0 = time.monotonic()
    run_campaign(LONG, out, executor="serial", analyse=False)
    lines = _lines(out)
    return Reference(lines, (time.monotonic() - t0) / len(lines))


@pytest.mark.slow
def test_records_are_identical_on_every_executor_and_chunking(small_ref: Path, tmp_path: Path) -> None:
    ref = (small_ref / TRIALS).read_bytes()
    for executor, chunk in (("process", 2), ("dask-local", 3)):
        out = tmp_path / executor
        summary = run_campaign(SMALL, out, executor=executor, workers=2, chunk=chunk, analyse=False)
        assert summary["run"]["trials_run"] == 6
        assert (out / TRIALS).read_bytes() == ref, executor


@pytest.mark.slow
def test_records_hold_the_schema_and_match_the_ground_truth(small_ref: Path) -> None:
    manifest = json.loads((small_ref / "manifest.json").read_text())
    nominal = {p["pose"]: np.array(p["nominal"]) for p in manifest["poses"]}
    assert [p["aid"] for p in manifest["poses"]] == ["cam_west", "cam_east"]
    records = [json.loads(line) for line in _lines(small_ref)]
    assert [(r["pose"], r["trial"]) for r in records] == [(p, t) for p in range(2) for t in range(3)]
    for r in records:
        assert set(r) == RECORD_KEYS
        assert r["seed"] == [7, 0, r["pose"], r["trial"]] and r["installation"] == 0
        # the reported covariance is its two parts; the model's parts at the truth are positive definite
        assert np.allclose(np.array(r["cov"]), np.array(r["cov_frame"]) + np.array(r["cov_sys"]))
        assert np.all(np.linalg.eigvalsh(np.array(r["pred_frame"])) > 0)
        assert np.all(np.linalg.eigvalsh(np.array(r["pred_sys"])) > 0)
        np.testing.assert_allclose(r["truth"], nominal[r["pose"]], atol=1e-9)  # the robot stands at the pose
        assert r["detected"], r["reason"]  # near-axis poses of the lab: the pipeline must find the robot
        e = np.array(r["estimate"]) - np.array(r["truth"])
        assert np.allclose(r["error"], [e[0], e[1], math.remainder(e[2], 2 * math.pi)], atol=1e-9)
        # measured: <= 0.30 cm and 0.20 deg over these six trials
        assert np.hypot(*e[:2]) < 0.01 and abs(r["error"][2]) < math.radians(0.6)
        assert np.all(np.linalg.eigvalsh(np.array(r["pred_cov"])) > 0)
        measured, true = r["features"]["measured"], r["features"]["true"]
        pairs = [(m, t) for m, t in zip(measured, true, strict=True) if m is not None and t is not None]
        # measured: LED centres <= 0.14 px from the true image points
        assert len(pairs) >= 3 and all(np.hypot(m[0] - t[0], m[1] - t[1]) < 0.45 for m, t in pairs)
        assert r["flags"] == {"wrong_id": False, "heading_flip": False}
    # every trial its own frame: the same pose, a new sensor-noise draw
    estimates_of_pose0 = {tuple(r["estimate"]) for r in records if r["pose"] == 0}
    assert len(estimates_of_pose0) == 3


@pytest.mark.slow
def test_landmark_records_measure_the_inner_frame(tmp_path: Path) -> None:
    run_campaign(
        CampaignSpec("landmark", poses=1, trials=2, seed=3, installations=0), tmp_path, executor="serial", analyse=False
    )
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert 1.0 <= manifest["poses"][0]["distance_m"] <= 2.0 and abs(manifest["poses"][0]["angle_deg"]) <= 20.0
    for r in (json.loads(line) for line in _lines(tmp_path)):
        assert r["sensor"] == "landmark" and r["aid"] == manifest["poses"][0]["aid"] and r["detected"]
        m, t = np.array(r["features"]["measured"]), np.array(r["features"]["true"])
        # measured: corners <= 0.034 px off, the pose <= 1.6 mm and 0.064 deg (1.1 m, 5 deg off the normal)
        assert np.max(np.linalg.norm(m - t, axis=1)) < 0.1
        assert np.hypot(*r["error"][:2]) < 0.005 and abs(r["error"][2]) < math.radians(0.2)
        assert np.all(np.linalg.eigvalsh(np.array(r["pred_cov"])) > 0)


@pytest.fixture
def start() -> Iterator[Callable[[list[str]], subprocess.Popen]]:
    """``start(args)`` runs ``python -m vispos ARGS``; whatever still runs when the test ends (a failed
    assertion, a deadline) is killed."""
    started: list[subprocess.Popen] = []

    def run(args: list[str]) -> subprocess.Popen:
        env = {**os.environ, "VISPOS_PROGRESS": "0"}
        # Ctrl-C as a shell gives it: a child inherits an ignored SIGINT (Python then installs no KeyboardInterrupt
        # handler), and the test process may ignore it by the time this test runs (seen in the full suite)
        started.append(
            subprocess.Popen(
                [sys.executable, "-m", "vispos", *args],
                cwd=REPO,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
            )
        )
        return started[-1]

    yield run
    for proc in started:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def _wait_for_lines(proc: subprocess.Popen, path: Path, more_than: int, timeout: float) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if path.exists() and path.read_bytes().count(b"\n") > more_than:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.02)
    raise AssertionError(f"no more than {more_than} records after {timeout:.0f} s")


def _interrupt(proc: subprocess.Popen, timeout: float) -> tuple[str, str]:
    """Ctrl-C, pressed again every 5 s until the process ends (as a user would when a busy machine is slow to
    react); its (stdout, stderr)."""
    t0 = time.monotonic()
    while True:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.communicate(timeout=5.0)
        except subprocess.TimeoutExpired:
            if time.monotonic() - t0 > timeout:
                raise


@pytest.mark.slow
def test_killed_and_interrupted_campaign_resumes_to_the_same_records(
    long_ref: Reference, tmp_path: Path, start: Callable[[list[str]], subprocess.Popen]
) -> None:
    out = tmp_path / "campaign"
    base = [
        "validate",
        "overhead",
        "--installations",
        "0",
        "--poses",
        "2",
        "--trials",
        "30",
        "--seed",
        "7",
        "--out",
        str(out),
    ]  # LONG
    path = out / TRIALS
    proc = start([*base, "--executor", "serial", "--chunk", "2"])
    _wait_for_lines(proc, path, 1, long_ref.deadline(2))
    proc.kill()  # SIGKILL: no chance to clean up
    proc.wait()
    killed = CampaignStore(out).read_records()
    assert 2 <= len(killed) < 60
    proc = start(
        [
            "validate",
            "overhead",
            "--resume",
            "--executor",
            "process",
            "--workers",
            "2",
            "--chunk",
            "2",
            "--out",
            str(out),
        ]
    )
    _wait_for_lines(proc, path, len(killed) + 1, long_ref.deadline(2))
    _, err = _interrupt(proc, long_ref.deadline(4))  # the tasks running finish or are cancelled
    assert proc.returncode == 130, err
    assert "--resume" in err and "interrupted" in err
    kept = CampaignStore(out).read_records()
    assert len(killed) < len(kept) < 60
    assert {(r["pose"], r["trial"]) for r in killed} <= {(r["pose"], r["trial"]) for r in kept}
    proc = start([*base, "--resume", "--executor", "serial"])
    _, err = proc.communicate(timeout=long_ref.deadline(60 - len(kept)))
    assert proc.returncode == 0, err
    assert _lines(out) == long_ref.lines


@pytest.mark.slow
def test_a_killed_worker_is_replaced_without_losing_or_repeating_a_trial(
    long_ref: Reference, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    result: dict[str, object] = {}

    def run() -> None:
        try:
            result["summary"] = run_campaign(LONG, tmp_path, executor="process", workers=2, chunk=2, analyse=False)
        except BaseException as exc:  # reported by the assertion below
            result["error"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    t0 = time.monotonic()
    while not ((tmp_path / TRIALS).exists() and (tmp_path / TRIALS).read_bytes().count(b"\n") >= 2):
        assert thread.is_alive() and time.monotonic() - t0 < long_ref.deadline(2), result
        time.sleep(0.02)
    workers = multiprocessing.active_children()
    assert workers
    os.kill(workers[0].pid, signal.SIGKILL)
    thread.join(long_ref.deadline(60))
    assert not thread.is_alive() and "error" not in result, result
    assert "executor broke" in capsys.readouterr().err
    assert _lines(tmp_path) == long_ref.lines


@pytest.mark.slow
def test_torn_last_line_is_dropped_and_the_trial_redone(small_ref: Path, tmp_path: Path) -> None:
    lines = _lines(small_ref)
    shutil.copy(small_ref / "manifest.json", tmp_path / "manifest.json")
    (tmp_path / TRIALS).write_bytes(b"".join(line + b"\n" for line in lines[:3]) + lines[3][:40])
    store = CampaignStore(tmp_path)
    assert len(store.read_records()) == 3
    assert (tmp_path / TRIALS).read_bytes().endswith(lines[3][:40])  # reading alone changes nothing
    summary = run_campaign(SMALL, tmp_path, executor="serial", resume=True, analyse=False)
    assert summary["run"]["trials_run"] == 3
    assert _lines(tmp_path) == lines


def test_a_manifest_or_setup_result_that_is_not_text_is_an_error_naming_it(tmp_path: Path) -> None:
    """Binary bytes (an image saved over the file) in the manifest or a setup result: a ValueError naming it."""
    store = CampaignStore(tmp_path)
    store.manifest_path.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(16))
    with pytest.raises(ValueError, match=f"{store.manifest_path}: not valid JSON"):
        store.read_manifest()
    store.setup_dir(0).mkdir(parents=True)
    bad = store.setup_dir(0) / "calibration.json"
    bad.write_bytes(b"\xff\xfe{}")
    with pytest.raises(ValueError, match=f"{bad}: not valid JSON"):
        store.setup_results(0)


def test_a_bad_line_inside_the_file_is_an_error_naming_it(tmp_path: Path) -> None:
    (tmp_path / TRIALS).write_text('{"pose": 0, "trial": 0}\nnot json\n{"pose": 0, "trial": 1}\n')
    with pytest.raises(ValueError, match="line 2"):
        CampaignStore(tmp_path).read_records()


@pytest.mark.slow
def test_resume_refuses_other_parameters_and_overwrites_only_with_force(small_ref: Path, tmp_path: Path) -> None:
    shutil.copytree(small_ref, tmp_path, dirs_exist_ok=True)
    for spec, key in (
        (CampaignSpec("overhead", poses=2, trials=4, seed=7, installations=0), "n_trials"),
        (CampaignSpec("overhead", poses=2, trials=3, seed=8, installations=0), "seed"),
        (CampaignSpec("landmark", poses=2, trials=3, seed=7, installations=0), "sensor"),
    ):
        with pytest.raises(ValueError, match=key):
            run_campaign(spec, tmp_path, executor="serial", resume=True, analyse=False)
    with pytest.raises(ValueError, match="already holds a campaign"):
        run_campaign(SMALL, tmp_path, executor="serial", analyse=False)
    with pytest.raises(ValueError, match="no campaign to resume"):
        run_campaign(SMALL, tmp_path / "empty", executor="serial", resume=True, analyse=False)
    assert _lines(tmp_path) == _lines(small_ref)
    run_campaign(
        CampaignSpec("overhead", poses=1, trials=2, seed=7, installations=0),
        tmp_path,
        executor="serial",
        force=True,
        analyse=False,
    )
    assert len(_lines(tmp_path)) == 2


def test_a_second_run_in_a_running_campaigns_folder_is_refused(
    small_ref: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """While a campaign holds its folder, a --resume or a --force there is refused (exit 2 naming the folder)
    and leaves its files as they are; once it is released the folder can be resumed."""
    folder = tmp_path / "running"
    folder.mkdir()
    for name in ("manifest.json", TRIALS):
        (folder / name).write_bytes((small_ref / name).read_bytes())
    before = (folder / TRIALS).read_bytes()
    with CampaignStore(folder).lock():
        with pytest.raises(ValueError, match="a campaign is running in this folder"):
            run_campaign(SMALL, folder, executor="serial", resume=True, analyse=False)
        assert (
            cli.main(
                [
                    "validate",
                    "overhead",
                    "--force",
                    "--poses",
                    "2",
                    "--trials",
                    "3",
                    "--seed",
                    "7",
                    "--installations",
                    "0",
                    "--executor",
                    "serial",
                    "--out",
                    str(folder),
                ]
            )
            == 2
        )
        assert f"{folder}: a campaign is running in this folder" in capsys.readouterr().err
        assert (folder / TRIALS).read_bytes() == before and (folder / "manifest.json").exists()
    summary = run_campaign(SMALL, folder, executor="serial", resume=True, analyse=False)
    assert summary["run"]["trials_run"] == 0


def test_bad_executor_specs_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for spec in ("bogus", "dask://nohost", "dask://:8786"):
        with pytest.raises(ValueError, match=spec.replace("/", ".")), open_executor(spec, 2):
            pass
    with pytest.raises(ValueError, match="workers"), open_executor("process", 0):
        pass
    assert cli.main(["validate", "overhead", "--executor", "bogus", "--out", str(tmp_path)]) == 2
    assert "error: unknown executor 'bogus'" in capsys.readouterr().err
    assert not (tmp_path / "manifest.json").exists()


def test_dask_specs_without_distributed_name_the_extra(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Dask is an optional extra: without it a Dask spec is refused before anything is written, naming it."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "distributed" else real(name, *a))
    for spec in ("dask-local", "dask://127.0.0.1:8786"):
        with pytest.raises(ValueError, match=r"vispos\[dask\]"), open_executor(spec, 2):
            pass
    with open_executor("serial") as ex:  # the others do not need it
        assert ex.submit(sum, [1, 2]).result() == 3
    assert cli.main(["validate", "overhead", "--executor", "dask-local", "--out", str(tmp_path)]) == 2
    assert "vispos[dask]" in capsys.readouterr().err
    assert not (tmp_path / "manifest.json").exists()
