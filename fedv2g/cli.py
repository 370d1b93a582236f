"""The `fedv2g` command line: one entry point, one module per subcommand group."""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# Before torch is imported: OpenMP threads that spin while waiting steal the cores from every other
# process of a run (grid, other EVs); measured 85x slower small updates with 2 loaded CPU cores (bench/train.py).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# Each module defines register(subparsers); imported lazily per module so that `fedv2g grid ...`
# does not pay for importing torch.
COMMAND_MODULES: tuple[str, ...] = ("grid", "data", "train", "launch", "experiment")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fedv2g",
        description="Federated SAC for EV charging (G2V/V2G) on a radial distribution network.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"fedv2g.commands.{name}").register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
