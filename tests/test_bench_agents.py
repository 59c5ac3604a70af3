"""``vispos bench agents`` (vispos.studies.bench.agents): one small run of every part on the real clock. The figures
depend on the machine's load, so only what the protocol guarantees on any clock is asserted: every exchange
answered, every negotiation ended (a result or a reported fallback), no double
award, the crashed PA's contract ended by its result deadline and the re-run left it out; and the medians are
the rounds' medians."""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import pytest

from vispos.cli import main

ROUNDS = 2
ARGS = ["--rounds", str(ROUNDS), "--requests", "100", "--negotiations", "20", "--load-duration", "1"]


@pytest.fixture(scope="module")
def result(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("bench") / "deep" / "agents.json"
    assert main(["bench", "agents", *ARGS, "--json", str(out)]) == 0
    return json.loads(out.read_text())


def rounds(result: dict, part: str, key: str) -> list:
    values = result[part][key]["rounds"]
    assert len(values) == ROUNDS
    return values


@pytest.mark.slow
def test_medians_are_the_rounds_medians(result: dict) -> None:
    assert result["rounds"] == ROUNDS and result["machine"]["cpu_count"] >= 1
    for part in ("transport", "faults", "load", "recovery"):
        for key, entry in result[part].items():
            values = entry["rounds"]
            if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
                assert entry["median"] == pytest.approx(statistics.median(values), abs=1e-5), (part, key)


@pytest.mark.slow
def test_transport_every_loss_retransmitted(result: dict) -> None:
    # every exchange was answered (a request that is not raises); with datagrams lost there were retransmissions
    # (how many more than losses depends on how late the answers came on this machine)
    for retransmitted, lost in zip(
        rounds(result, "transport", "retransmitted"), rounds(result, "transport", "lost"), strict=True
    ):
        assert lost > 0 and retransmitted > 0
    assert result["transport"]["expected_retransmissions"]["median"] == pytest.approx(100 * 0.36 / 0.64, abs=0.1)
    latency = zip(
        *(rounds(result, "transport", k) for k in ("latency_p50_ms", "latency_p99_ms", "latency_max_ms")), strict=True
    )
    for p50, p99, top in latency:
        assert 0 < p50 <= p99 <= top


@pytest.mark.slow
def test_faults_every_negotiation_ends(result: dict) -> None:
    for n, results, fallbacks, double in zip(
        rounds(result, "faults", "negotiations"),
        rounds(result, "faults", "results"),
        rounds(result, "faults", "fallbacks"),
        rounds(result, "faults", "multiple_awards"),
        strict=True,
    ):
        assert n == 20 and results + fallbacks == n and double == 0
    for reasons in rounds(result, "faults", "failure_reasons"):
        assert all(r.startswith("fallback after ") for r in reasons)


@pytest.mark.slow
def test_load_and_recovery(result: dict) -> None:
    for n, completed in zip(rounds(result, "load", "negotiations"), rounds(result, "load", "completed"), strict=True):
        assert n >= 8 and 0 <= completed <= n  # eight robots each end at least one negotiation
    # the crashed PA never answers: its contract ends in a result timeout and the re-run goes elsewhere
    assert set(rounds(result, "recovery", "crashed_outcome")) == {"result_timeout"}
    for crashed, ok, contractor, award, done in zip(
        *(
            rounds(result, "recovery", k)
            for k in ("crashed", "ok", "contractor", "award_after_crash_s", "result_after_crash_s")
        ),
        strict=True,
    ):
        assert contractor != crashed and (contractor is not None) == ok
        assert award is None or (award > 0 and (done is None or done >= award))


def test_bad_arguments_are_refused(tmp_path: Path) -> None:
    assert main(["bench", "agents", "--rounds", "0"]) == 2
    assert main(["bench", "agents", "--json", str(tmp_path)]) == 2
