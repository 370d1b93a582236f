"""`flwr run .` on Flower's Simulation Engine: every EV's ClientApp runs at once (server.sim_patch).

10 EVs: more than the 6 ClientApps that Flower 1.42's default thread pool runs at once on 2 cores,
so without the patch 4 EVs could not start before the first 6 had ended their round, and the grid
would count them idle where they were missing (the 30-EV fleet runs the same way: the README's
`flwr run` line, tests/test_flwr_run.py at a small size). The ServerApp spawns the grid service for
the run (grid-spawn = true in pyproject). About 3 GB of memory, ~1 minute on 2 cores.
"""

from __future__ import annotations

import pytest
from service_helpers import free_port
from sim_helpers import flwr_sim_run

from fedv2g.loopback_launcher import resolve_prices

pytestmark = pytest.mark.slow  # real processes or whole runs: outside the fast lane

EVS = 10


def test_simulation_runs_all_clientapps_at_once(tmp_path):
    grid_port = free_port()
    # pyproject's price settings (auto, no folder), as `flwr run .` uses them: the grid and every
    # ClientApp, each run from Flower's copy of the app, must find the same prices this process does.
    source, folder = resolve_prices()
    run = flwr_sim_run(tmp_path, EVS, {
        "num-server-rounds": 1, "episodes-per-round": 1, "num-evs": EVS, "learning-starts": 24,
        "batch-size": 16, "gradient-steps": 1, "grid-spawn": True, "grid-address": f"127.0.0.1:{grid_port}",
        "first-slot-deadline-s": 240.0, "out-dir": str(tmp_path / "server"), "state-dir": str(tmp_path / "state"),
    })
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    grid_log = (tmp_path / "server" / "grid.log").read_text()
    assert f"episode 0: {EVS} EVs, 24 slots" in grid_log, grid_log[-2000:]
    assert " 0 idle EV-slots" in grid_log, grid_log[-2000:]  # all of them stepped together, none waited out
    expected = f"real prices from {folder}" if source == "isone" else "SYNTHETIC prices"
    assert expected in grid_log, grid_log[:600]  # and the EVs agreed (check_same_prices), or the run failed
    assert (tmp_path / "server" / "global-round-000.npz").exists()
