"""The command lines that start a grid service process (`fedv2g grid serve`, options of grid.serve_options),
and a run's grid kept running: what the ServerApp, the local launcher, the benches and the tests start.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import IO

from common.processes import Restarting
from common.run_spec import RunSpec
from grid.service_config import GridServiceConfig


def run_serve_command(run: RunSpec, *, host: str | None = None, solver: str = "sweep",
                      secret_file: str | Path | None = None) -> list[str]:
    """The `fedv2g grid serve --run-config` command of a run: the grid of `run.grid_address` (listening
    on `host`, default the address's own), with the run's credentials file unless `secret_file` is given."""
    address_host, port = run.grid_address.rsplit(":", 1)
    cmd = [sys.executable, "-m", "fedv2g", "grid", "serve", "--host", host or address_host, "--port", port,
           "--solver", solver, "--run-config", run.to_text()]
    secret = secret_file or run.grid_secret_file
    # A run without a grid secret (the Simulation Engine's spawned grid on this machine) says so.
    return cmd + (["--secret-file", str(secret)] if secret else ["--insecure"])


def kept_grid(run: RunSpec, log: IO[str], *, secret_file: str | Path | None = None,
              env: dict[str, str] | None = None) -> Restarting:
    """The run's grid service, started again whenever it dies during the run, as a resumed run's grid
    (it opens at a round's first episode, where the EVs replay their round: client.rounds). It stops
    by itself when this process ends without stopping it (a ServerApp that `flwr stop` kills)."""
    with_parent = ["--parent-pid", str(os.getpid())]
    return Restarting([*run_serve_command(run, secret_file=secret_file), *with_parent],
                      [*run_serve_command(run.model_copy(update={"resume": True}), secret_file=secret_file),
                       *with_parent], log, name="the grid service", env=env)


def serve_command(config: GridServiceConfig, *, port: int, host: str = "127.0.0.1",
                  secret_file: str | Path | None = None, price_source: str | None = None,
                  price_dir: str | Path | None = None, world: str | None = None) -> list[str]:
    """The `fedv2g grid serve` command line for `config` without a run (a grid of its own, as tests start)."""
    cmd = [sys.executable, "-m", "fedv2g", "grid", "serve", "--host", host, "--port", str(port),
           "--case", config.case, "--solver", config.solver, "--num-evs", str(config.num_evs),
           "--slots", str(config.slots_per_episode), "--slot-deadline-s", str(config.slot_deadline_s),
           "--first-slot-deadline-s", str(config.first_slot_deadline_s), "--seed", str(config.seed),
           "--wire", config.wire]
    cmd += ["--secret-file", str(secret_file)] if secret_file else ["--insecure"]
    if price_source:
        cmd += ["--price-source", price_source]
    if price_dir:
        cmd += ["--price-dir", str(price_dir)]
    if world:
        cmd += ["--world", world]
    return cmd
