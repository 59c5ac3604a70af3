"""The OA, two rendering PAs and an RA as separate OS processes on loopback (``python -m vispos agent
...``): positioning works across processes, ``agent ping`` answers, a PA killed by its pid mid-contract ends
its contract in a result timeout and the negotiation re-runs without it (the other PA's result, or a reported
fallback), and the PA restarted (new epoch) on the same port is accepted again. Every process is stopped with
SIGTERM and must exit cleanly.

These processes run on the real clock, so the test asserts only what the protocol decides; its waits are
generous: 20-30 s for events that took at most ~2 s beside two CPU hogs, 300 s for a process start (at most
~20 s there). The recovery time after the kill is a wall-clock
figure: ``vispos bench agents`` measures it."""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # renders, calibrations or processes: seconds to minutes

ROOT = Path(__file__).resolve().parent.parent
BID_WINDOW_S = 1.0
POSE = "4.7,3.0,0.2"  # under both overhead cameras
START_S = 300.0
"""How long a process may take to start (imports, a PA's testbed): up to 20 s measured beside two CPU hogs."""
WAITS: list[tuple[float, float]] = []
"""(seconds waited, timeout) of every event awaited: printed, so the timeouts' margin is on record."""


STATE_HOME = tempfile.mkdtemp(prefix="vispos-test-state-")
"""The agents' replay state of this run (not the user's ``~/.local/state``)."""


class Agent:
    """A child process running one agent; its JSON event lines are collected by a reader thread."""

    def __init__(self, *args: str) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "VISPOS_NO_PROGRESS": "1", "XDG_STATE_HOME": STATE_HOME}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "vispos", "agent", *args],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.events: queue.Queue = queue.Queue()
        self.history: list[dict] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with contextlib.suppress(json.JSONDecodeError):
                self.events.put(json.loads(line))

    def next(self, predicate=lambda e: True, timeout: float = 30.0) -> dict:
        start = time.monotonic()
        end = start + timeout
        while True:
            remaining = end - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"no matching event within {timeout} s; stderr: {self.stderr_tail()}")
            try:
                event = self.events.get(timeout=remaining)
            except queue.Empty:
                continue
            self.history.append(event)
            if predicate(event):
                WAITS.append((time.monotonic() - start, timeout))
                return event

    def stderr_tail(self) -> str:
        if self.proc.poll() is None:
            return "(running)"
        return self.proc.stderr.read()[-2000:]

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


@pytest.fixture
def agents():
    started: list[Agent] = []

    def spawn(*args: str) -> Agent:
        agent = Agent(*args)
        started.append(agent)
        return agent

    yield spawn
    for agent in started:
        agent.stop()


def test_separate_processes_kill_recover_restart(agents) -> None:
    oa = agents("oa", "--ttl", "2.0")  # four heartbeat periods of the members
    oa_addr = "{}:{}".format(*oa.next(lambda e: e["event"] == "started", timeout=START_S)["address"])
    pa_args = ("--oa", oa_addr, "--bid-window", str(BID_WINDOW_S), "--frame-interval", "0.1")
    pas = {cam: agents("pa", "--camera", cam, *pa_args) for cam in ("cam_west", "cam_east")}
    started = {cam: p.next(lambda e: e["event"] == "started", timeout=START_S) for cam, p in pas.items()}
    ra = agents(
        "ra",
        "--robot",
        "labmate",
        "--pose",
        POSE,
        "--oa",
        oa_addr,
        "--period",
        "0.3",
        "--bid-window",
        str(BID_WINDOW_S),
        "--result-grace",
        "0.3",
    )
    assert ra.next(lambda e: e["event"] == "started", timeout=START_S)["tasks"] == ["ovr_loc_passive"]
    first = ra.next(lambda e: e["event"] == "positioned" and e["ok"], timeout=30)
    assert first["contractor"] in {"pa_cam_west", "pa_cam_east"} and first["error_cm"] < 10.0

    # vispos agent ping: an authenticated answer from another process
    ping = subprocess.run(
        [sys.executable, "-m", "vispos", "agent", "ping", oa_addr, "--timeout", "2"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert ping.returncode == 0, ping.stderr
    assert json.loads(ping.stdout)["name"] == "oa"

    # kill the PA that gets the next award, by its pid, while it works on the contract
    for p in pas.values():  # forget the awards so far
        while not p.events.empty():
            p.history.append(p.events.get())
    victim_cam = None
    awarded = None
    end = time.monotonic() + 20
    while victim_cam is None and time.monotonic() < end:
        for cam, p in pas.items():
            try:
                event = p.events.get(timeout=0.01)
            except queue.Empty:
                continue
            if event["event"] == "awarded":
                victim_cam, awarded = cam, event
                break
    assert victim_cam is not None, "no award seen"
    os.kill(pas[victim_cam].proc.pid, signal.SIGKILL)
    t_kill = time.time()
    victim = f"pa_{victim_cam}"
    other = next(f"pa_{c}" for c in pas if c != victim_cam)
    outcome = ra.next(lambda e: e["event"] == "positioned" and e["attempts"][0]["conv"] == awarded["conv"])
    attempts = outcome["attempts"]
    assert attempts[0]["awarded"] == victim and attempts[0]["outcome"] == "result_timeout"
    assert len(attempts) == 2 and attempts[1]["candidates"] == [other]  # re-run without the dead PA
    if outcome["ok"]:
        assert outcome["contractor"] == other == attempts[1]["awarded"] and attempts[1]["outcome"] == "inform"
    else:  # the other PA missed its deadline too: a reported fallback
        assert outcome["reason"].startswith("fallback after ") and attempts[1]["outcome"] != "inform"
    recovered_result_s = attempts[1]["started_at"] + attempts[1]["result_s"] - t_kill
    print(f"kill -> re-run's end {recovered_result_s:.3f} s (bid window {BID_WINDOW_S} s; ok {outcome['ok']})")

    # the dead PA drops out of the directory (heartbeat expiry): later calls go to the other PA only
    ra.next(lambda e: e["event"] == "positioned" and e["attempts"][0]["candidates"] == [other], timeout=20)

    # restarted on the same port with a new epoch: accepted and awarded again (it is the better PA here)
    port = str(started[victim_cam]["address"][1])
    pas[victim_cam] = agents("pa", "--camera", victim_cam, "--port", port, *pa_args)
    again = pas[victim_cam].next(lambda e: e["event"] == "started", timeout=START_S)
    assert again["epoch"] > started[victim_cam]["epoch"]
    back = ra.next(lambda e: e["event"] == "positioned" and e["contractor"] == victim, timeout=30)
    assert back["ok"]

    # clean shutdown of every process on SIGTERM
    for agent in (ra, *pas.values(), oa):
        if agent is pas[victim_cam] or agent.proc.poll() is None:
            assert agent.stop() == 0, agent.stderr_tail()
            assert agent.next(lambda e: e["event"] == "stopped", timeout=5)
    print("waits (s / timeout s):", ", ".join(f"{w:.2f}/{limit:g}" for w, limit in WAITS))
