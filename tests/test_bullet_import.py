"""PyBullet is imported without its build banner (``sim.bullet``): a command's standard error holds its own
messages only."""

import subprocess
import sys


def test_importing_the_simulator_prints_nothing():
    run = subprocess.run(
        [sys.executable, "-c", "import sim.world, sim.render, sim.patterns; print('ok')"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert run.stdout == "ok\n" and run.stderr == ""
