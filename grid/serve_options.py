"""The command line of `fedv2g grid serve`: its options, and the service config and EVs' world they
give, from `--run-config` as the run's EVs build theirs (common.task) or from the separate options.

grid.spawn writes these options for a grid process it starts; grid.bootstrap runs the service
they describe.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from common import task
from common.ev_world.config import EVWorldConfig, world_fields
from common.run_config_text import parse_run_config_text
from common.run_options import add_spec_options, spec_options
from common.run_profiles import build_spec
from common.run_spec import GRID_PORT, RunSpec
from grid.restart_marker import recorded_episode
from grid.service_config import GridServiceConfig

# The run settings a grid alone takes as options (common.run_options.add_spec_options: --num-evs or --evs, ...);
# with `--run-config` the run sets them, and they, --config and --wire are not given.
GRID_SETTINGS = ("num_evs", "seed", "slot_deadline_s", "first_slot_deadline_s", "world", "price_source", "price_dir")


def add_serve_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `fedv2g grid serve`: what grid.spawn's `serve_command` and `run_serve_command`
    write and `serve_settings` reads. The run settings (GRID_SETTINGS), --config and --wire default to None so
    that a clash with --run-config shows; `serve_settings` puts in the service config's defaults."""
    d = GridServiceConfig.model_fields  # the defaults are the service config's
    parser.add_argument("--run-config", default=None, metavar="TEXT",
                        help="the run's config in `flwr run --run-config` syntax: the fleet size, seed, deadlines, "
                        "world and prices come from it, as every EV of the run takes them (common.task)")
    parser.add_argument("--case", default=d["case"].default)
    parser.add_argument("--solver", choices=("sweep", "ipopt"), default=d["solver"].default)
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0 in a container)")
    parser.add_argument("--port", type=int, default=GRID_PORT)
    parser.add_argument("--slots", type=int, default=d["slots_per_episode"].default,
                        help="slots per episode (24: one day; 120: a 5-day trip)")
    parser.add_argument("--wire", choices=("slots", "batch"), default=None,
                        help="how EVs submit an episode: slots, one slot at a time (on a Session stream or by "
                        "unary Submit), or batch, the whole episode in one Submit that the grid solves at once; "
                        f"a submission of the other kind is refused (default {d['wire'].default}; a run config's "
                        "episode-batching and episode-wire decide it)")
    parser.add_argument("--split", choices=("train", "test"), default="train", help="price days to draw from")
    parser.add_argument("--config", type=Path, default=None,
                        help="EV world config (JSON file), as the EVs use: its prices, and its battery for the "
                        "power limits of eq. (8); --world's preset, --price-source and --price-dir override it")
    parser.add_argument("--secret-file", type=Path, default=None,
                        help="per-EV credentials: each EV's token is HMAC-SHA256(secret, ev_id) (needed unless "
                        "--insecure)")
    parser.add_argument("--insecure", action="store_true",
                        help="serve without credentials: anyone who reaches the port may act for any EV")
    parser.add_argument("--tls-cert", type=Path, default=None, help="server certificate (PEM) for TLS")
    parser.add_argument("--tls-key", type=Path, default=None, help="server private key (PEM)")
    parser.add_argument("--tls-client-ca", type=Path, default=None, help="CA of client certificates: mTLS")
    parser.add_argument("--restart-marker", type=Path, default=None, metavar="PATH",
                        help="a file the grid creates when it starts and where it records each episode it opens; "
                        "a grid that finds it was started again (a container's restart policy) and opens the "
                        "first episode of the recorded round (or of the next), where the EVs replay their round")
    parser.add_argument("--parent-pid", type=int, default=None, metavar="PID",
                        help="stop when process PID, the one that started this grid, is gone (a ServerApp "
                        "killed by `flwr stop` leaves no grid behind)")
    add_spec_options(parser, GRID_SETTINGS)


def serve_settings(args: argparse.Namespace) -> tuple[GridServiceConfig, EVWorldConfig]:
    """The service config and the EVs' world of parsed `grid serve` options: from `--run-config` as the
    run's EVs build theirs (common.task), or from the separate options. ValueError for a clash or a bad value."""
    if args.run_config is not None:
        given = [f"--{name.replace('_', '-')}" for name in spec_options(args, GRID_SETTINGS)]
        given += [flag for flag, value in (("--config", args.config), ("--wire", args.wire)) if value is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: the run config (--run-config) sets these; give one or the other")
        # what the text leaves out is pyproject's, as Flower gives every process of a run (`flwr run .`)
        run = RunSpec.from_flower({**build_spec("simulation").to_flower(), **parse_run_config_text(args.run_config)})
        if args.restart_marker is not None and args.restart_marker.exists():
            run = run.model_copy(update={"resume": True})  # as grid.spawn.kept_grid starts it again
        config = GridServiceConfig(case=args.case, solver=args.solver, slots_per_episode=args.slots,
                                   **task.grid_settings(run))
        return restarted(config, args.restart_marker), run.world_config()
    world_data = json.loads(args.config.read_text()) if args.config else {}
    if args.world:  # a preset, or JSON of world fields
        world_data.update(world_fields(args.world))
    world = EVWorldConfig.model_validate(world_data)
    return restarted(service_config(args, world), args.restart_marker), world.with_run_prices(args.price_source,
                                                                                               args.price_dir)


def restarted(config: GridServiceConfig, marker: Path | None) -> GridServiceConfig:
    """`config` with its restart marker: the grid records there each episode it opens, and a grid that
    finds a recorded episode was started again and opens the first episode of that round, where the
    fleet replays (client.rounds). A marker that records none (the grid died before an episode)
    leaves a run-config grid resumable at any round's first episode, as a resumed run is."""
    if marker is None:
        return config
    update: dict[str, Any] = {"episode_record": str(marker)}
    episode = recorded_episode(marker)
    if episode is not None:
        update["first_episode"] = episode - episode % config.round_length
    return config.model_copy(update=update)


def service_config(args: argparse.Namespace, world: EVWorldConfig) -> GridServiceConfig:
    """The service config of parsed separate `grid serve` options and the EVs' world (its battery gives
    eq. (8)'s limits, its fleet the stations each EV is given at Join)."""
    options = (("num_evs", "num_evs"), ("slot_deadline_s", "slot_deadline_s"),
               ("first_slot_deadline_s", "first_slot_deadline_s"), ("seed", "seed"), ("wire", "wire"))
    given = {field: getattr(args, option) for field, option in options if getattr(args, option) is not None}
    return GridServiceConfig(case=args.case, solver=args.solver, slots_per_episode=args.slots, **given,
                             **task.world_grid_settings(world))
