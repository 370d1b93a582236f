"""`fedv2g launch [--local]`: grid service, SuperLink, one SuperNode per EV and the run, on loopback.

Loopback is the only mode: `--local` is accepted, as README.md and docs/ write it, and changes nothing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from common.run_config import FlowerRunConfig


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "launch", help="run the distributed system as real local processes",
        description="Start the grid service, flower-superlink and N flower-supernode processes on loopback, "
        "submit the FedSAC run, wait for it, and stop everything on exit or Ctrl-C.",
    )
    p.add_argument("--local", action="store_true",
                   help="accepted, and changes nothing: a launch on this host's loopback is the only mode, "
                   "and the default")
    p.add_argument("--evs", type=int, default=None, help="EVs, one SuperNode each (run config num-evs; default 3)")
    p.add_argument("--rounds", type=int, default=None, help="federated rounds (num-server-rounds; default 2)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per round (episodes-per-round; default 4)")
    p.add_argument("--algo", default=None, help="sac | sac-marl | ddpg-marl | td3-marl | fedsac (algo)")
    p.add_argument("--seed", type=int, default=None, help="run seed (seed)")
    p.add_argument("--episode-batching", action="store_true", default=None,
                   help="each EV chooses an episode's actions first and sends them as --episode-wire says")
    p.add_argument("--episode-wire", choices=("batch", "slots"), default=None,
                   help="with --episode-batching: one submission per episode solved as one batch (batch), or "
                   "one per slot on the grid's per-slot barrier (slots)")
    p.add_argument("--resume", action="store_true", default=None,
                   help="continue the run in --out from its last saved round (give the same settings)")
    p.add_argument("--run-config", default="", metavar="TEXT",
                   help="any other run-config keys, in `flwr run --run-config` syntax (pyproject.toml lists "
                   "them, common/run_config.py says what each does): e.g. 'gradient-steps=12 batch-size=128'")
    p.add_argument("--out", type=Path, default=Path("runs/launch"))
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds before the run is abandoned")
    p.set_defaults(func=run_launch)


# A small run for one machine, where the options and --run-config leave these unset: 2 rounds of pyproject's 4
# episodes, so that each EV's warm-up (128 transitions) ends in round 1.
SMALL_RUN = {"num-evs": 3, "num-server-rounds": 2}
# Options of this command that set a run-config key.
RUN_FLAGS = {"evs": "num-evs", "rounds": "num-server-rounds", "episodes": "episodes-per-round", "algo": "algo",
             "seed": "seed", "episode_batching": "episode-batching", "episode_wire": "episode-wire",
             "resume": "resume"}


def run_of(args: argparse.Namespace) -> FlowerRunConfig:
    """The run config of the options: --run-config's keys and the options' own; ValueError for a bad value
    or a key given both ways."""
    from common.run_config import FlowerRunConfig, parse_run_config_text

    given = parse_run_config_text(args.run_config)
    flags = {key: getattr(args, name) for name, key in RUN_FLAGS.items() if getattr(args, name) is not None}
    both = sorted(set(given) & set(flags))
    if both:
        raise ValueError(f"{', '.join(both)}: given in --run-config and as an option; give one")
    return FlowerRunConfig.from_flower({**SMALL_RUN, **flags, **given})


def run_launch(args: argparse.Namespace) -> int:
    from fedv2g.launch import launch_local

    try:
        run = run_of(args)
    except ValueError as exc:
        print(f"fedv2g launch: error: {exc}", file=sys.stderr)
        return 2
    print(f"launching grid, superlink and {run.num_evs} supernodes; logs in {args.out / 'logs'}", file=sys.stderr)
    try:
        rc = launch_local(run, args.out, timeout_s=args.timeout)
    except KeyboardInterrupt:
        print("fedv2g launch: interrupted; every process it started is stopped", file=sys.stderr)
        return 130
    except (ValueError, RuntimeError, TimeoutError, OSError) as exc:  # ValueError: the run config
        print(f"fedv2g launch: error: {exc}", file=sys.stderr)
        return 2
    print(f"run finished (flwr run exit code {rc}); server checkpoints in {args.out / 'server'}", file=sys.stderr)
    return rc
