"""Contract Net over a real network: agent processes in separate Linux network namespaces, faults from the
kernel's ``tc netem`` (``vispos negotiate --experiment netns``; paper 4.2-4.3).

The other agents experiments run every agent in one process on loopback, with loss injected by the transport
(:mod:`vispos.agents.faults`). Here each agent is its own ``vispos agent`` process in its own network namespace: the
operator agent, two perception agents (the scenario's first two overhead cameras, ``--model-only``: results
drawn from the uncertainty model, so the run measures the protocol, not the renderer) and two robot agents
(the scenario's first two robots at their start poses). The namespaces are joined by veth pairs to a bridge in a
hub namespace, on a private /24 that exists only inside them, so no datagram of the run touches the machine's
own network. Where the kernel has ``sch_netem``, every agent's interface delays (mean and jitter, so datagrams
are reordered), loses, duplicates and reorders what it sends (:class:`Netem`): each datagram crosses one such
interface on its way.

Needs root (``ip netns``). :func:`unavailable` and :func:`netem_unavailable` say in words why a machine does
not allow the run; the command then refuses with that reason, and the tests skip with it.

What is checked, from the agents' own event lines (``started``, ``awarded``, ``positioned``): every negotiation
ended, with a result or a reported fallback; no conversation was awarded to more than one perception agent
(the PAs' ``awarded`` lines and the robots' attempts agree); every result came from the agent awarded its
conversation.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.scenario import Scenario

__all__ = ["Netem", "NetnsError", "netem_unavailable", "run_netns", "scenario_path", "unavailable"]

SUBNET = "10.231.7"
"""The private /24 of the run (inside its namespaces only); the OA is .1, the other agents follow."""
OA_PORT = 5000
START_TIMEOUT_S = 120.0


class NetnsError(OSError):
    """The machine does not allow the run, or setting up its network failed (the message says which)."""


@dataclass(frozen=True)
class Netem:
    """The faults every agent's interface applies to what it sends (``tc qdisc ... netem``): ``loss`` and
    ``duplicate`` probabilities, ``delay_ms`` +- ``jitter_ms`` (uniform), ``reorder`` the probability that a
    datagram skips the delay (and so overtakes those before it)."""

    loss: float = 0.2
    delay_ms: float = 50.0
    jitter_ms: float = 20.0
    duplicate: float = 0.05
    reorder: float = 0.25

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ValueError(f"netem {name} must be a probability in [0, 1), got {v!r}")
        if not (0.0 <= self.jitter_ms <= self.delay_ms <= 10_000.0):
            raise ValueError(
                f"netem needs 0 <= jitter <= delay <= 10000 ms, got {self.jitter_ms!r} and {self.delay_ms!r}"
            )
        if self.reorder > 0 and self.delay_ms <= 0:
            raise ValueError("netem reordering needs a delay (--delay-ms > 0)")

    @property
    def active(self) -> bool:
        """Whether any fault is set."""
        return any(v > 0 for v in asdict(self).values())

    def tc_args(self) -> list[str]:
        """The ``netem`` options."""
        args = []
        if self.delay_ms > 0:
            args += ["delay", f"{self.delay_ms:g}ms", f"{self.jitter_ms:g}ms"]
        if self.loss > 0:
            args += ["loss", f"{100 * self.loss:g}%"]
        if self.duplicate > 0:
            args += ["duplicate", f"{100 * self.duplicate:g}%"]
        if self.reorder > 0:
            args += ["reorder", f"{100 * self.reorder:g}%"]
        return args


def _run(argv: Sequence[str]) -> subprocess.CompletedProcess:
    return subprocess.run(list(argv), capture_output=True, text=True, check=False)


def _must(argv: Sequence[str]) -> None:
    res = _run(argv)
    if res.returncode != 0:
        raise NetnsError(f"{' '.join(argv)}: {res.stderr.strip() or res.stdout.strip()}")


def unavailable() -> str | None:
    """Why this machine cannot run agents in network namespaces (None when it can): not root, no ``ip``, or
    the kernel refuses a namespace or a veth pair."""
    if os.name != "posix" or not hasattr(os, "geteuid"):
        return "network namespaces are a Linux feature"
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns); this process is not root"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    probe = f"vp{os.getpid()}probe"
    res = _run(["ip", "netns", "add", probe])
    if res.returncode != 0:
        return f"ip netns add failed: {res.stderr.strip()}"
    try:
        res = _run(["ip", "-n", probe, "link", "add", "va", "type", "veth", "peer", "name", "vb"])
        if res.returncode != 0:
            return f"the kernel refuses a veth pair: {res.stderr.strip()}"
    finally:
        _run(["ip", "netns", "del", probe])
    return None


def netem_unavailable() -> str | None:
    """Why ``tc netem`` cannot be used here (None when it can; checked inside a namespace of its own)."""
    return unavailable() or _netem_missing()


def _netem_missing() -> str | None:
    """Why ``tc netem`` is missing on a machine that allows namespaces (None when it is there)."""
    if shutil.which("tc") is None:
        return "the tc command (iproute2) is not installed"
    probe = f"vp{os.getpid()}netem"
    _must(["ip", "netns", "add", probe])
    try:
        res = _run(["ip", "netns", "exec", probe, "tc", "qdisc", "add", "dev", "lo", "root", "netem", "delay", "1ms"])
        if res.returncode != 0:
            return f"tc netem is not available ({res.stderr.strip()}: the kernel has no sch_netem module)"
    finally:
        _run(["ip", "netns", "del", probe])
    return None


class Namespaces:
    """One namespace per agent, each with ``eth0`` on :data:`SUBNET` joined by a veth pair to the bridge of a hub
    namespace; all of them deleted on exit (their interfaces with them)."""

    def __init__(self, agents: Sequence[str]) -> None:
        tag = f"vp{os.getpid()}"
        self.hub = f"{tag}-hub"
        self.names = {a: f"{tag}-{a}" for a in agents}
        self.address = {a: f"{SUBNET}.{i + 1}" for i, a in enumerate(agents)}
        self._made: list[str] = []

    def __enter__(self) -> Namespaces:
        try:
            for ns in (self.hub, *self.names.values()):
                _must(["ip", "netns", "add", ns])
                self._made.append(ns)
                _must(["ip", "-n", ns, "link", "set", "lo", "up"])
            _must(["ip", "-n", self.hub, "link", "add", "br0", "type", "bridge"])
            _must(["ip", "-n", self.hub, "link", "set", "br0", "up"])
            for i, (agent, ns) in enumerate(self.names.items()):
                port = f"p{i}"
                _must(["ip", "-n", self.hub, "link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", ns])
                _must(["ip", "-n", self.hub, "link", "set", port, "master", "br0", "up"])
                _must(["ip", "-n", ns, "addr", "add", f"{self.address[agent]}/24", "dev", "eth0"])
                _must(["ip", "-n", ns, "link", "set", "eth0", "up"])
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for ns in reversed(self._made):
            _run(["ip", "netns", "del", ns])
        self._made.clear()

    def netem(self, agent: str, netem: Netem) -> None:
        """Apply ``netem`` to what ``agent`` sends."""
        _must(
            [
                "ip",
                "netns",
                "exec",
                self.names[agent],
                "tc",
                "qdisc",
                "add",
                "dev",
                "eth0",
                "root",
                "netem",
                *netem.tc_args(),
            ]
        )

    def command(self, agent: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside ``agent``'s namespace."""
        return ["ip", "netns", "exec", self.names[agent], *argv]


class _Agent:
    """One agent process and the JSON event lines it prints (read by a thread)."""

    def __init__(self, name: str, argv: list[str]) -> None:
        self.name = name
        self.events: list[dict[str, Any]] = []
        self.stderr: list[str] = []
        self.proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
        )
        self._threads = [
            threading.Thread(target=self._read, args=(self.proc.stdout, True), daemon=True),
            threading.Thread(target=self._read, args=(self.proc.stderr, False), daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _read(self, stream: Any, events: bool) -> None:
        for line in stream:
            if events:
                with contextlib.suppress(json.JSONDecodeError):
                    self.events.append(json.loads(line))
            else:
                self.stderr.append(line.rstrip())

    def wait_event(self, kind: str, timeout: float) -> dict[str, Any]:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for e in list(self.events):
                if e.get("event") == kind:
                    return e
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise NetnsError(
            f"agent {self.name} printed no {kind!r} event (exit {self.proc.poll()}): " + " | ".join(self.stderr[-5:])
        )

    def stop(self, timeout: float = 30.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for t in self._threads:
            t.join(timeout=5.0)


@contextlib.contextmanager
def _agents() -> Iterator[list[_Agent]]:
    started: list[_Agent] = []
    try:
        yield started
    finally:
        for a in reversed(started):
            a.stop()


def run_netns(
    scenario: Scenario,
    scenario_file: str | None,
    negotiations: int,
    netem: Netem,
    *,
    seed: int = 7,
    bid_window_s: float = 0.3,
) -> dict[str, Any]:
    """Run ``negotiations`` positioning negotiations (split over two robots) between agent processes in network
    namespaces with ``netem`` on every interface (module docstring), and return what they printed, checked."""
    why = unavailable()
    if why is not None:
        raise NetnsError(f"the netns experiment cannot run here: {why}")
    why = _netem_missing() if netem.active else None
    if why is not None:
        raise NetnsError(
            f"the netns experiment cannot run here: {why}; --loss 0 --delay-ms 0 --jitter-ms 0 "
            "--duplicate 0 --reorder 0 runs it without faults"
        )
    if len(scenario.cameras) < 2 or len(scenario.robots) < 2:
        raise ValueError(f"scenario {scenario.name!r}: the netns experiment needs two overhead cameras and two robots")
    if negotiations < 2:
        raise ValueError("--negotiations must be >= 2 (one per robot at least)")
    cams = [c.name for c in scenario.cameras[:2]]
    robots = scenario.robots[:2]
    names = ["oa", "pa1", "pa2", "ra1", "ra2"]
    counts = [negotiations // 2 + negotiations % 2, negotiations // 2]
    base = [sys.executable, "-m", "vispos", "agent"]
    with tempfile.TemporaryDirectory(prefix="vispos-netns-") as state, Namespaces(names) as ns, _agents() as agents:
        if netem.active:
            for a in names:
                ns.netem(a, netem)
        common = ["--state-dir", state]
        scen = [] if scenario_file is None else ["--scenario", scenario_file]
        oa_addr = f"{ns.address['oa']}:{OA_PORT}"
        agents.append(
            _Agent(
                "oa",
                ns.command(
                    "oa", [*base, "oa", "--bind", ns.address["oa"], "--port", str(OA_PORT), "--ttl", "5", *common]
                ),
            )
        )
        agents[-1].wait_event("started", START_TIMEOUT_S)
        member = ["--oa", oa_addr, "--bid-window", f"{bid_window_s:g}", *scen, *common]
        for i, cam in enumerate(cams):
            a = f"pa{i + 1}"
            agents.append(
                _Agent(
                    a,
                    ns.command(
                        a,
                        [
                            *base,
                            "pa",
                            "--bind",
                            "0.0.0.0",
                            "--camera",
                            cam,
                            "--model-only",
                            "--seed",
                            str(seed + i),
                            *member,
                        ],
                    ),
                )
            )
        for a in agents[1:]:
            a.wait_event("started", START_TIMEOUT_S)
        t0 = time.time()
        ras = []
        for i, (robot, n) in enumerate(zip(robots, counts, strict=True)):
            a = f"ra{i + 1}"
            pose = ",".join(f"{v:.6f}" for v in robot.start)
            ras.append(
                _Agent(
                    a,
                    ns.command(
                        a,
                        [
                            *base,
                            "ra",
                            "--bind",
                            ns.address[a],
                            "--robot",
                            robot.name,
                            "--pose",
                            pose,
                            "--count",
                            str(n),
                            "--period",
                            "0.05",
                            "--seed",
                            str(seed + 10 + i),
                            *member,
                        ],
                    ),
                )
            )
        agents.extend(ras)
        deadline = time.monotonic() + 60.0 + 10.0 * max(counts)
        for ra in ras:
            ra.proc.wait(timeout=max(deadline - time.monotonic(), 1.0))
        wall = time.time() - t0
    return _summary(agents, negotiations, netem, ns, wall)  # the agents stopped, their events read


def _summary(agents: list[_Agent], negotiations: int, netem: Netem, ns: Namespaces, wall_s: float) -> dict[str, Any]:
    pa_names = {e["name"] for a in agents if a.name.startswith("pa") for e in a.events if e.get("event") == "started"}
    awards: dict[str, list[str]] = {}
    for a in agents:
        for e in a.events:
            if e.get("event") == "awarded":
                awards.setdefault(str(e["conv"]), []).append(str(e["name"]))
    outcomes = [e for a in agents if a.name.startswith("ra") for e in a.events if e.get("event") == "positioned"]
    ok = [o for o in outcomes if o["ok"]]
    robot_awards: dict[str, set[str]] = {}
    for o in outcomes:
        for att in o.get("attempts", []):
            if att.get("awarded"):
                robot_awards.setdefault(str(att["conv"]), set()).add(str(att["awarded"]))
    multiple = sorted(
        {c for c, who in awards.items() if len(set(who)) > 1} | {c for c, who in robot_awards.items() if len(who) > 1}
    )

    def from_awarded(o: dict[str, Any]) -> bool:
        return o["contractor"] in pa_names and any(
            att.get("awarded") == o["contractor"] and o["contractor"] in awards.get(str(att["conv"]), [])
            for att in o.get("attempts", [])
        )

    bad = set(multiple)

    def correct(o: dict[str, Any]) -> bool:
        convs = {str(att["conv"]) for att in o.get("attempts", [])}
        return (from_awarded(o) if o["ok"] else bool(o.get("reason"))) and not convs & bad

    lat = np.array([o["latency_s"] for o in outcomes], dtype=float) * 1e3
    return {
        "negotiations": negotiations,
        "outcomes": len(outcomes),
        "completed_correctly": sum(1 for o in outcomes if correct(o)),
        "results": len(ok),
        "fallbacks": len(outcomes) - len(ok),
        "reruns": sum(1 for o in outcomes if len(o.get("attempts", [])) > 1),
        "conversations": len({*awards, *robot_awards}),
        "awarded_conversations": len(awards),
        "multiple_awards": len(multiple),
        "bad_conversations": multiple,
        "results_not_from_the_awarded_agent": sum(1 for o in ok if not from_awarded(o)),
        "latency_p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
        "latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
        "wall_s": wall_s,
        "netem": {**asdict(netem), "applied": netem.active, "tc": netem.tc_args()},
        "network": {
            "subnet": f"{SUBNET}.0/24",
            "namespaces": list(ns.names.values()),
            "hub": ns.hub,
            "addresses": ns.address,
        },
        "agents": {a.name: {"exit": a.proc.returncode, "events": len(a.events)} for a in agents},
    }


def scenario_path(path: str | None) -> str | None:
    """The scenario file the agent processes load (None: the embedded one), absolute."""
    return None if path is None else str(Path(path).resolve())
