"""`fedv2g launch --local`: grid service, SuperLink, one SuperNode per EV and the run, on loopback."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "launch", help="run the distributed system as real local processes",
        description="Start the grid service, flower-superlink and N flower-supernode processes on loopback, "
        "submit the FedSAC run, wait for it, and stop everything on exit or Ctrl-C.",
    )
    p.add_argument("--local", action="store_true", required=True, help="on this machine (the only mode)")
    p.add_argument("--evs", type=int, default=3, help="EVs, one SuperNode each")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--episodes", type=int, default=2, help="episodes per round")
    p.add_argument("--algo", default="fedsac")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--gradient-steps", type=int, default=6)
    p.add_argument("--learning-starts", type=int, default=512)
    p.add_argument("--batch-size", type=int, default=512)
    p.add_argument("--episode-batching", action="store_true",
                   help="each EV submits an episode's slots together; the grid solves them in one batch")
    p.add_argument("--episode-wire", choices=("batch", "slots"), default="batch",
                   help="with --episode-batching: one submission per episode solved as one batch (batch), or "
                   "one per slot on the grid's per-slot barrier (slots)")
    p.add_argument("--out", type=Path, default=Path("runs/launch"))
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out from its last saved round (give the same settings)")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds before the run is abandoned")
    p.set_defaults(func=run_launch)


def run_launch(args: argparse.Namespace) -> int:
    from fedv2g.launch import launch_local

    if args.evs < 1 or args.rounds < 1 or args.episodes < 1:
        print("fedv2g launch: error: --evs, --rounds and --episodes must be >= 1", file=sys.stderr)
        return 2
    print(f"launching grid, superlink and {args.evs} supernodes; logs in {args.out / 'logs'}", file=sys.stderr)
    try:
        rc = launch_local(args.evs, args.rounds, args.episodes, args.out, seed=args.seed, algo=args.algo,
                          gradient_steps=args.gradient_steps, learning_starts=args.learning_starts,
                          batch_size=args.batch_size, timeout_s=args.timeout,
                          episode_batching=args.episode_batching, episode_wire=args.episode_wire,
                          resume=args.resume)
    except KeyboardInterrupt:
        print("fedv2g launch: interrupted; every process it started is stopped", file=sys.stderr)
        return 130
    except (ValueError, RuntimeError, TimeoutError, OSError) as exc:  # ValueError: the run config
        print(f"fedv2g launch: error: {exc}", file=sys.stderr)
        return 2
    print(f"run finished (flwr run exit code {rc}); server checkpoints in {args.out / 'server'}", file=sys.stderr)
    return rc
