"""Flower ServerApp: the rounds of Algorithm 2, run by Flower's `Strategy.start` (server.strategy).

The ServerApp reads the run config, records it (or, resuming, checks it against the run it
continues and takes that run's last global model), starts the grid service when the run asks for
it, and hands the rounds to `FleetStrategy.start`. A reply that is an error, that is malformed
(server.replies), or that never comes (a vanished EV), is left out: the round goes on.

With `grid-spawn`, the ServerApp starts the grid service for the run (the Simulation Engine's
`flwr run .`) and stops it at the end.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator
from pathlib import Path

from flwr.app import Context
from flwr.serverapp import Grid as FlowerGrid
from flwr.serverapp import ServerApp

from common.logs import log_fedv2g
from common.processes import Restarting
from common.reaper import start_reaper
from common.run_spec import RunSpec
from common.tracking import tensorboard
from server.aggregation import make_rule, to_array_record
from server.checkpoints import METRICS_FILE, arrays_sha256, check_or_save_run_config, last_round, rebuild_metrics
from server.sim_patch import widen_simulation_thread_pool
from server.strategy import FleetStrategy

log = logging.getLogger("fedv2g.server")
app = ServerApp()
widen_simulation_thread_pool()  # no effect outside the Simulation Engine's process


@app.main()
def main(flower_grid: FlowerGrid, context: Context) -> None:
    """The run: `flower_grid` is Flower's link to the SuperNodes (not the power grid, which the grid
    service owns)."""
    log_fedv2g()
    start_reaper(os.getpid())  # `flwr stop` kills this process: what it started goes with it
    cfg = RunSpec.from_flower(context.run_config)
    out = Path(cfg.out_dir)
    check_or_save_run_config(out, cfg)
    # Before the first average there is no global model here: each EV starts round 0 from the fleet's
    # first model (Algorithm 2, line 1), which it builds itself (client.training.first_global_model).
    last, global_arrays = last_round(out) if cfg.resume else (-1, None)
    if last >= 0:
        log.info("resuming after round %d, global model sha256 %s", last, arrays_sha256(global_arrays))
        rebuild_metrics(out / METRICS_FILE, last)
    board = tensorboard(out / "tensorboard")
    with spawned_grid(cfg), contextlib.closing(board) if board is not None else contextlib.nullcontext():
        strategy = FleetStrategy(cfg, make_rule(cfg), first_round=last + 1, board=board)
        strategy.start(flower_grid, to_array_record(global_arrays or {}), num_rounds=cfg.num_server_rounds - last - 1,
                       timeout=cfg.round_timeout_s)


@contextlib.contextmanager
def spawned_grid(cfg: RunSpec) -> Iterator[Restarting | None]:
    """`fedv2g grid serve` for this run, when asked for: started again if it dies during the run (as
    a resumed run's grid, which opens at a round's first episode, where the EVs replay their round:
    client.rounds), stopped whatever happens."""
    if not cfg.grid_spawn:
        yield None
        return
    from grid.spawn import kept_grid

    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # the grid reads the run config as every EV does (common.task)
    with (out / "grid.log").open("a") as log_file, kept_grid(cfg, log_file) as grid:
        yield grid
