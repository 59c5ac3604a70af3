"""``vispos negotiate``: Fig. 9 and Fig. 10 with rendering agents, and a short load run (8 robots, 2 MODEL-ONLY
PAs), checked against the ground truth and the models; the figure writers; bad input.

Fig. 9, Fig. 10 (``vispos negotiate --virtual-clock``) and the load run run on the virtual clock of
:mod:`vispos.agents.clock` (rendering and the pipelines take no protocol time), so they check what the protocol decides,
not whether this machine answered in time (on a busy machine's real clock Fig. 9's requests may time out and the
robot drift on odometry); without ``--virtual-clock`` ``vispos negotiate`` runs them on the real clock, and
``vispos bench agents`` prints the wall-clock figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sim.scenario import load_scenario
from uncertainty.ellipse import area95, chi2_quantile_2dof
from uncertainty.gaussian import PoseEstimate
from vispos.agents import clock
from vispos.agents.experiments import run_load
from vispos.cli import main


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("negotiate")
    assert main(["negotiate", "--experiment", "fig9", "--virtual-clock", "--out", str(folder)]) == 0
    assert main(["negotiate", "--experiment", "fig10", "--virtual-clock", "--out", str(folder)]) == 0
    return folder


LOAD = {"robots": 8, "duration_s": 3.0, "service_s": 0.05}


@pytest.fixture(scope="module")
def virtual() -> dict:
    """A 3 s load run on the virtual clock, and its served jobs."""
    served: list[dict] = []
    load = clock.run_virtual(run_load(load_scenario(), **LOAD, record=served))
    return {"load": load, "served": served}


def read(out: Path, name: str) -> dict:
    return json.loads((out / f"{name}.json").read_text())


@pytest.mark.slow
def test_fig9_both_strategies(out: Path) -> None:
    data = read(out, "fig9")
    path = np.asarray(data["path"])
    length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    for key in ("negotiation", "first_available"):
        d = data[key]
        prof = d["profile"]
        d_m = [p["d_m"] for p in prof]
        assert d["requests"] >= 3 and 0 <= d["failed"] <= d["requests"]
        assert d["peak_area95_cm2"] == max(p["area95_cm2"] for p in prof)
        assert np.all(np.diff(d_m) >= 0) and d_m[-1] >= 0.95 * length
        assert max(p["error_cm"] for p in prof) < 30.0  # positioning keeps the truth close
        for r in d["request_log"]:
            assert r["area_before_cm2"] > data["config"]["request_area95_cm2"]
            if r["ok"]:
                assert r["area_after_cm2"] < r["area_before_cm2"]
                bids = r["bids"]
                if key == "negotiation":
                    assert r["contractor"] == min(bids, key=bids.get)
                else:  # the first proposer in directory order that is not too busy (not the first to answer)
                    first = next(c for c in r["candidates"] if c in bids and c not in r["too_busy"])
                    assert r["contractor"] == first
    # the same true trajectory noise: the two runs start identically
    assert data["negotiation"]["profile"][:5] == data["first_available"]["profile"][:5]


@pytest.mark.slow
def test_fig10_cooperative_positioning(out: Path) -> None:
    data = read(out, "fig10")
    b = data["robot_b"]
    pa_bids = [v["area95_cm2"] for k, v in data["bids"].items() if k.startswith("pa_")]
    assert pa_bids and b in data["bids"]  # the open call: the PAs and B bid, the smallest wins
    assert data["open_call"]["awarded"] == min(data["bids"], key=lambda k: data["bids"][k]["area95_cm2"])
    # the call to the robots only: B is the one candidate
    first = data["attempts"][0]
    assert first["awarded"] == b and sorted(first["rejected"]) == sorted(n for n in first["candidates"] if n != b)
    # B answers in time on the protocol's clock (on a busy machine's real clock it may not: then the re-run,
    # without B, goes to a camera PA; tests/test_contract_net.py checks that path)
    assert data["ok"] and data["awarded"] == b and len(data["attempts"]) == 1
    steps = {s["step"]: s for s in data["steps"]}
    own = PoseEstimate.from_dict(steps["own_merged"])
    z = PoseEstimate.from_dict(steps["relative_measured"])
    composed = own.compound(z.inverse())  # X_A = X_B (+) (-)Z, both steps' uncertainty
    np.testing.assert_allclose(composed.mean, steps["composed"]["pose"], atol=1e-9)
    np.testing.assert_allclose(composed.cov, steps["composed"]["cov"], rtol=1e-9, atol=1e-15)
    assert area95(composed.cov) > area95(own.cov)  # composing adds uncertainty
    e = np.asarray(steps["composed"]["pose"][:2]) - np.asarray(data["true_pose_a"][:2])
    nees = float(e @ np.linalg.solve(np.asarray(steps["composed"]["cov"])[:2, :2], e))
    assert nees < chi2_quantile_2dof(0.999)  # the truth inside the 99.9 % ellipse
    assert data["a_after_merge"]["area95_cm2"] < min(steps["composed"]["area95_cm2"], data["a_prior"]["area95_cm2"])


@pytest.mark.slow
def test_load_run(virtual: dict) -> None:
    data, served = virtual["load"], virtual["served"]
    robots, s = LOAD["robots"], LOAD["service_s"]
    # no faults and no machine time: every contract delivers its result, the invariants hold
    assert data["robots"] == robots and data["negotiations"] >= robots
    assert data["lost_contracts"] == 0 and data["completed"] == data["negotiations"] == data["contracts_awarded"]
    inv = data["invariants"]
    assert inv["conversations"] == data["negotiations"]
    assert inv["multiple_awards"] == 0 and inv["proposals_undecided"] == 0 and inv["proposals_decided_twice"] == 0
    assert 0 < data["latency_p50_ms"] <= data["latency_p99_ms"]
    # queueing shows in the bids ...
    assert data["t_loc_mean_s"] > data["t_loc_idle_s"] == s
    # ... and bounds the time taken: T_loc = (jobs queued + running + 1) * s at the bid; by the award at most the
    # other robots' jobs can have joined the queue, and the job itself takes s
    assert len(served) == data["contracts_awarded"]
    for job in served:
        assert s - 1e-9 <= job["took_s"] <= job["t_loc_s"] + (robots - 1) * s + 1e-9


@pytest.mark.slow
def test_figures_are_written(out: Path) -> None:
    """``vispos negotiate`` draws Figs. 9 and 10 beside their JSON, as the report does."""
    assert (out / "fig9.png").stat().st_size > 10_000 and (out / "fig10.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    "argv",
    [
        ["negotiate", "--experiment", "load", "--duration", "0", "--out", "{tmp}"],
        ["negotiate", "--experiment", "fig9", "--out", "{file}"],
        ["agent", "ra", "--robot", "labmate", "--pose", "1,2", "--oa", "127.0.0.1:9"],
        ["agent", "ra", "--robot", "nobody", "--pose", "1,2,0", "--oa", "127.0.0.1:9"],
        ["agent", "pa", "--camera", "cam_west", "--oa", "localhost"],
        ["agent", "pa", "--camera", "cam_west", "--oa", "127.0.0.1:9", "--key-file", "{tmp}/missing.key"],
        ["agent", "ping", "127.0.0.1:9", "--timeout", "0.2"],
    ],
)
def test_bad_input_is_a_clear_error(argv: list[str], tmp_path: Path, capsys) -> None:
    (tmp_path / "file").write_text("x")
    args = [a.format(tmp=tmp_path, file=tmp_path / "file") for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err  # (the development-key warning may come first)
    assert err.strip().splitlines()[-1].startswith("error: ") and "Traceback" not in err
