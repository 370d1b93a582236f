"""`fedv2g experiment run`, `reference`, `deviation`, `table` and `figures`: the algorithms on the same seeds
(fedv2g.experiment), Table I over seeds (fedv2g.tables) and the figures (fedv2g.plots)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    exp = subparsers.add_parser("experiment", help="train and compare the algorithms over seeds (Table I)")
    sub = exp.add_subparsers(dest="experiment_command", required=True, metavar="ACTION")
    run = sub.add_parser("run", help="train and evaluate every (algorithm, seed) not yet finished, then the tables "
                         "and figures",
                         description="Resumable: a finished run is never redone, a stopped one resumes from its "
                         "last round, a changed setting is refused naming it.")
    run.add_argument("--profile", default="study",
                     help="study (the default world; about 100 min on 2 cores for 5 x 3 runs), study-table-i (the same "
                     "in the table-i world) or tiny")
    run.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    run.add_argument("--algos", nargs="+", default=None,
                     help="algorithms to run (default: the paper's five, sac sac-marl ddpg-marl td3-marl fedsac; "
                     "also fedsac-per, and the discrete head's fedsac-discrete sac-marl-discrete sac-discrete, which "
                     "run with its tuning: common.run_profiles.HEAD_TUNING)")
    run.add_argument("--out", type=Path, default=Path("results/study"))
    run.add_argument("--device", default="cpu")
    run.add_argument("--no-progress", action="store_true")
    run.set_defaults(func=run_experiment)
    ref = sub.add_parser("reference", help="the clairvoyant reference on the test days (runs/clairvoyant.json)",
                         description="A planner that knows each test day in advance: a feasible schedule scored "
                         "exactly (MILP coordinate ascent, HiGHS) and the grid-free upper bound (fedv2g.clairvoyant).")
    ref.add_argument("--profile", default="study", help="study, study-table-i or tiny")
    ref.add_argument("--out", type=Path, default=Path("results/study"))
    ref.set_defaults(func=run_reference)
    dev = sub.add_parser("deviation", help="each EV's best response to a finished run's fleet (runs/deviation-*.json)",
                         description="How far a policy is from an equilibrium: each EV in turn replaces its day "
                         "by its best response to the others' recorded powers (fedv2g.clairvoyant.unilateral_gains).")
    dev.add_argument("--profile", default="study")
    dev.add_argument("--out", type=Path, default=Path("results/study"))
    dev.add_argument("--algo", required=True, help="a finished run's algorithm, or a reference: random, "
                     "always-max, rule-based, least-laxity, spread")
    dev.add_argument("--seed", type=int, default=0)
    dev.add_argument("--days", type=int, default=10)
    dev.add_argument("--overwrite", action="store_true", help="replace a deviation of other days (kept otherwise)")
    dev.set_defaults(func=run_deviation)
    table = sub.add_parser("table", help="write table.md and table.json from the finished runs in --out")
    table.add_argument("--out", type=Path, default=Path("results/study"))
    table.set_defaults(func=run_table)
    figures = sub.add_parser("figures", help="Figs. 6, 10 and 11 (PNG and PDF) from the finished runs in --out")
    figures.add_argument("--out", type=Path, default=Path("results/study"))
    figures.add_argument("--figures", type=Path, default=None, help="folder for the figures (default: OUT/figures)")
    figures.add_argument("--overwrite", action="store_true",
                         help="replace the figures a --figures folder already holds (refused otherwise)")
    figures.set_defaults(func=run_figures)


def run_experiment(args: argparse.Namespace) -> int:
    from common.algorithms import PAPER_ALGOS
    from fedv2g import experiment

    try:
        experiment.run_experiment(args.profile, args.seeds, args.algos or list(PAPER_ALGOS), args.out,
                                  progress=not args.no_progress, device=args.device)
    except (ValueError, OSError) as exc:
        print(f"fedv2g experiment run: error: {exc}", file=sys.stderr)
        return 2
    code = run_table(args)
    args.figures, args.overwrite = None, False
    return code or run_figures(args)


def _not_an_experiment(out: Path) -> str | None:
    """Why `out` is no folder of `fedv2g experiment run`'s (whose table and figures these commands rewrite),
    or None: a train run's table.md, or a folder of the user's, is not theirs to replace."""
    from fedv2g.results import EXPERIMENT_FILE

    if (out / EXPERIMENT_FILE).exists():
        return None
    return (f"{out} is not an experiment's folder (no {EXPERIMENT_FILE}; `fedv2g experiment run --out` makes "
            "one): its files are kept")


def run_reference(args: argparse.Namespace) -> int:
    from fedv2g import experiment

    path = experiment.write_clairvoyant(args.profile, args.out)
    print(path.read_text())
    return 0


def run_deviation(args: argparse.Namespace) -> int:
    from fedv2g import experiment

    try:
        if (why := _not_an_experiment(args.out)) is not None:
            raise ValueError(why)
        path = experiment.write_deviation(args.profile, args.out, args.algo, args.seed, args.days,
                                          overwrite=args.overwrite)
    except ValueError as exc:
        print(f"fedv2g experiment deviation: error: {exc}", file=sys.stderr)
        return 2
    print(path.read_text())
    return 0


def run_table(args: argparse.Namespace) -> int:
    from fedv2g.tables import write_tables

    if (why := _not_an_experiment(args.out)) is not None:
        print(f"fedv2g experiment table: error: {why}", file=sys.stderr)
        return 2
    md, js = write_tables(args.out)
    print(md.read_text())
    print(f"tables: {md}, {js}")
    return 0


def run_figures(args: argparse.Namespace) -> int:
    from fedv2g.plots import FIGURE_FILES, write_figures

    if (why := _not_an_experiment(args.out)) is not None:
        print(f"fedv2g experiment figures: error: {why}", file=sys.stderr)
        return 2
    held = sorted(args.figures.glob(FIGURE_FILES)) if args.figures is not None else []
    if held and not args.overwrite:
        print(f"fedv2g experiment figures: error: {held[0]} exists: its figures are kept; choose another "
              "--figures, or pass --overwrite to replace them", file=sys.stderr)
        return 2
    for path in write_figures(args.out, args.figures):
        print(path)
    return 0
