"""Contract Net between agent processes in separate network namespaces (vispos.studies.netns_run).

Where the machine does not allow namespaces (not root, no iproute2) or the kernel has no ``sch_netem``, the
tests that need them skip and say why; the options and the refusal are checked everywhere.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from vispos.studies.netns_run import Netem, netem_unavailable, run_netns, unavailable

NO_NETNS = unavailable()
NO_NETEM = netem_unavailable()


def test_netem_options_and_their_checks() -> None:
    assert Netem().tc_args() == ["delay", "50ms", "20ms", "loss", "20%", "duplicate", "5%", "reorder", "25%"]
    off = Netem(0.0, 0.0, 0.0, 0.0, 0.0)
    assert not off.active and off.tc_args() == []
    for bad in ({"loss": 1.0}, {"duplicate": -0.1}, {"jitter_ms": 60.0}, {"delay_ms": 0.0, "jitter_ms": 0.0}):
        with pytest.raises(ValueError):
            Netem(**bad)


def _own_namespaces() -> list[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.startswith("vp")]


@pytest.mark.skipif(NO_NETNS is not None, reason=f"network namespaces not allowed here: {NO_NETNS}")
def test_negotiations_between_processes_in_namespaces(lab) -> None:
    """20 negotiations between five agent processes, each in its own namespace (the PAs bound to every
    interface, so the directory must publish where they are reached): every one ends with a result from the PA
    awarded its conversation, no conversation has two awards, and the namespaces are gone afterwards."""
    before = _own_namespaces()
    result = run_netns(lab, None, 20, Netem(0.0, 0.0, 0.0, 0.0, 0.0))
    assert result["outcomes"] == 20 and result["completed_correctly"] == 20
    assert result["multiple_awards"] == 0 and result["results_not_from_the_awarded_agent"] == 0
    assert result["results"] + result["fallbacks"] == 20
    assert all(a["exit"] == 0 for a in result["agents"].values()), result["agents"]
    assert _own_namespaces() == before


@pytest.mark.slow
@pytest.mark.skipif(NO_NETEM is not None, reason=f"real network faults not possible here: {NO_NETEM}")
def test_negotiations_under_netem_faults(lab) -> None:
    """200 negotiations with 20 % loss, 50 +- 20 ms delay, 5 % duplication and 25 % reordering on every
    agent's interface: all end correctly (a result from the awarded PA, or a reported fallback), one award
    per conversation."""
    result = run_netns(lab, None, 200, Netem())
    print(
        {
            k: result[k]
            for k in ("completed_correctly", "results", "fallbacks", "reruns", "latency_p50_ms", "latency_p99_ms")
        }
    )
    assert result["outcomes"] == 200 and result["completed_correctly"] == 200
    assert result["multiple_awards"] == 0 and result["results_not_from_the_awarded_agent"] == 0


@pytest.mark.skipif(NO_NETEM is None, reason="netem is available here: the run is not refused")
def test_the_command_refuses_faults_it_cannot_apply(tmp_path) -> None:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "vispos",
            "negotiate",
            "--experiment",
            "netns",
            "--negotiations",
            "4",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 2
    assert "cannot run here" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "netns.json").exists()
