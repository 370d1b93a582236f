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
from common.ev_config import EVWorldConfig
from common.run_config import FlowerRunConfig
from grid.world import GridServiceConfig, recorded_episode

# Options that the run config decides when one is given (`--run-config`): the one or the other.
RUN_OPTIONS = {"evs": "--evs", "seed": "--seed", "deadline": "--deadline", "first_deadline": "--first-deadline",
               "config": "--config", "world": "--world", "price_source": "--price-source",
               "price_dir": "--price-dir", "wire": "--wire"}


def add_serve_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `fedv2g grid serve`: what grid.spawn's `serve_command` and `run_serve_command`
    write and `serve_settings` reads. Options of RUN_OPTIONS default to None so that a clash with --run-config
    shows; `serve_settings` puts in the service config's defaults."""
    d = GridServiceConfig.model_fields  # the defaults are the service config's
    parser.add_argument("--run-config", default=None, metavar="TEXT",
                        help="the run's config in `flwr run --run-config` syntax: the fleet size, seed, deadlines, "
                        "world and prices come from it, as every EV of the run takes them (common.task)")
    parser.add_argument("--case", default=d["case"].default)
    parser.add_argument("--solver", choices=("sweep", "ipopt"), default=d["solver"].default)
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0 in a container)")
    parser.add_argument("--port", type=int, default=50151)
    parser.add_argument("--evs", type=int, default=None, help=f"EVs of each episode (default {d['n_evs'].default})")
    parser.add_argument("--slots", type=int, default=d["slots_per_episode"].default,
                        help="slots per episode (24: one day; 120: a 5-day trip)")
    parser.add_argument("--deadline", type=float, default=None,
                        help=f"seconds a slot waits for missing EVs (default {d['slot_deadline_s'].default:g})")
    parser.add_argument("--first-deadline", type=float, default=None,
                        help="seconds an episode's first slot waits (clients may still be starting; default "
                        f"{d['first_slot_deadline_s'].default:g})")
    parser.add_argument("--seed", type=int, default=None,
                        help=f"run seed: picks each episode's price day (default {d['world_seed'].default})")
    parser.add_argument("--wire", choices=("slots", "batch"), default=None,
                        help="how EVs submit an episode: slots, one slot at a time (on a Session stream or by "
                        "unary Submit), or batch, the whole episode in one Submit that the grid solves at once; "
                        "a submission of the other kind is refused (default slots; a run config's "
                        "episode-batching and episode-wire decide it)")
    parser.add_argument("--split", choices=("train", "test"), default="train", help="price days to draw from")
    parser.add_argument("--config", type=Path, default=None,
                        help="EV world config (JSON), as the EVs use: its prices, and its battery for the "
                        "power limits of eq. (8)")
    parser.add_argument("--world", default=None,
                        help="world preset of the EVs (table-i, paper, alternative): its test days decide the "
                        "training days the grid draws from (overrides --config's preset)")
    parser.add_argument("--price-source", choices=("auto", "isone", "synthetic"), default=None,
                        help="real ISO-NE files, the synthetic year, or auto (overrides --config)")
    parser.add_argument("--price-dir", type=Path, default=None, help="folder of ISO-NE price files")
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


def serve_settings(args: argparse.Namespace) -> tuple[GridServiceConfig, EVWorldConfig]:
    """The service config and the EVs' world of parsed `grid serve` options: from `--run-config` as the
    run's EVs build theirs (common.task), or from the separate options. ValueError for a clash or a bad value."""
    if args.run_config is not None:
        given = [flag for key, flag in RUN_OPTIONS.items() if getattr(args, key) is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: the run config (--run-config) sets these; give one or the other")
        run = FlowerRunConfig.from_text(args.run_config)
        if args.restart_marker is not None and args.restart_marker.exists():
            run = run.model_copy(update={"resume": True})  # as grid.spawn.kept_grid starts it again
        config = GridServiceConfig(case=args.case, solver=args.solver, slots_per_episode=args.slots,
                                   **task.grid_settings(run))
        return restarted(config, args.restart_marker), task.world_config(run)
    world_data = json.loads(args.config.read_text()) if args.config else {}
    if args.world:
        world_data["preset"] = args.world
    world = EVWorldConfig.model_validate(world_data)
    price_fields = {**({"source": args.price_source} if args.price_source else {}),
                    **({"data_dir": args.price_dir} if args.price_dir else {})}
    return restarted(service_config(args, world), args.restart_marker), world.with_prices(**price_fields)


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
        update["first_episode"] = episode - episode % config.episodes_per_round
    return config.model_copy(update=update)


def service_config(args: argparse.Namespace, world: EVWorldConfig) -> GridServiceConfig:
    """The service config of parsed separate `grid serve` options and the EVs' world (its battery gives
    eq. (8)'s limits, its fleet the stations each EV is given at Join)."""
    d = GridServiceConfig.model_fields

    def given(value: Any, field: str) -> Any:
        return d[field].default if value is None else value

    return GridServiceConfig(
        case=args.case, solver=args.solver, n_evs=given(args.evs, "n_evs"), slots_per_episode=args.slots,
        slot_deadline_s=given(args.deadline, "slot_deadline_s"),
        first_slot_deadline_s=given(args.first_deadline, "first_slot_deadline_s"),
        world_seed=given(args.seed, "world_seed"), wire=given(args.wire, "wire"), **task.world_grid_settings(world),
    )
