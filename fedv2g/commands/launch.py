"""`fedv2g launch [--local]`: grid service, SuperLink, one SuperNode per EV and the run, on loopback.

Loopback is the only mode: `--local` is accepted, as README.md and docs/ write it, and changes nothing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from common.run_config_text import parse_run_config_text
from common.run_options import add_spec_options, spec_names, spec_options
from common.run_profiles import build_spec
from common.run_spec import RunSpec


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "launch", help="run the distributed system as real local processes",
        description="Start the grid service, flower-superlink and N flower-supernode processes on loopback, "
        "submit the FedSAC run, wait for it, and stop everything on exit or Ctrl-C.",
    )
    p.add_argument("--local", action="store_true",
                   help="accepted, and changes nothing: a launch on this host's loopback is the only mode, "
                   "and the default")
    p.add_argument("--run-config", default="", metavar="TEXT",
                   help="run settings in `flwr run --run-config` syntax (pyproject.toml lists them, "
                   "common/run_spec.py says what each does), e.g. 'gradient-steps=12 batch-size=128'; the same as "
                   "the options below, each of which may be given one way only")
    p.add_argument("--out", type=Path, default=Path("runs/launch"))
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds before the run is abandoned")
    p.add_argument("--forward-ev", type=int, action="append", default=[], metavar="K",
                   help="EV K reaches the grid through a TCP forwarder process of its own (logs/forward-ev-K.log), "
                   "where a network fault can be injected: freezing it (SIGSTOP) cuts that EV's link (repeatable)")
    add_spec_options(p, LAUNCH_SETTINGS)
    p.set_defaults(func=run_launch)


# What a launch takes from its options: every setting of a distributed run but where its processes meet
# and write, which the launcher decides (fedv2g.loopback_launcher.launch_local).
LAUNCH_SETTINGS = tuple(n for n in spec_names("distributed") if n not in ("grid_address", "grid_spawn",
                                                                          "grid_secret_file", "out_dir", "state_dir"))


def run_of(args: argparse.Namespace) -> RunSpec:
    """The run of the options: the `launch` profile (common.run_profiles.PROFILES), --run-config's keys and the
    options' own; ValueError for a bad value or a setting given both ways."""
    given = {k.replace("-", "_"): v for k, v in parse_run_config_text(args.run_config).items()}
    flags = spec_options(args, LAUNCH_SETTINGS)
    both = sorted(set(given) & set(flags))
    if both:
        raise ValueError(f"{', '.join(n.replace('_', '-') for n in both)}: given in --run-config and as an option; "
                         "give one")
    return build_spec("launch", {**given, **flags})


def run_launch(args: argparse.Namespace) -> int:
    from fedv2g.loopback_launcher import launch_local

    try:
        run = run_of(args)
    except ValueError as exc:
        print(f"fedv2g launch: error: {exc}", file=sys.stderr)
        return 2
    print(f"launching grid, superlink and {run.num_evs} supernodes; logs in {args.out / 'logs'}", file=sys.stderr)
    try:
        rc = launch_local(run, args.out, timeout_s=args.timeout, forward_evs=args.forward_ev)
    except KeyboardInterrupt:
        print("fedv2g launch: interrupted; every process it started is stopped", file=sys.stderr)
        return 130
    except (ValueError, RuntimeError, TimeoutError, OSError) as exc:  # ValueError: the run config
        print(f"fedv2g launch: error: {exc}", file=sys.stderr)
        return 2
    print(f"run finished (flwr run exit code {rc}); server checkpoints in {args.out / 'server'}", file=sys.stderr)
    return rc
