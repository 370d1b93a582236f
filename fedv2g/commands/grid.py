"""`fedv2g grid`: solve (one slot's power flow / OPF), serve (the grid service: grid.serve_options's options, run by
grid.bootstrap) and token (an EV's credential for a grid secret)."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np


def _ev_power(text: str) -> tuple[int, float]:
    bus, sep, mw = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return int(bus), float(mw)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--ev-power expects BUS=MW (e.g. 12=0.03), got {text!r}") from None


def register(subparsers: argparse._SubParsersAction) -> None:
    grid = subparsers.add_parser("grid", help="the distribution grid: power flow, OPF")
    grid_sub = grid.add_subparsers(dest="grid_command", required=True, metavar="GRID_COMMAND")
    solve = grid_sub.add_parser(
        "solve",
        help="solve one slot on a MATPOWER case",
        description="Solve one hourly slot: substation power, losses and voltages, for optional EV powers.",
    )
    solve.add_argument("--case", default="case74ds", help="MATPOWER case name or .m file (default: case74ds)")
    solve.add_argument("--solver", choices=("ipopt", "sweep"), default="sweep",
                       help="ipopt: the AC OPF in Pyomo; sweep: the fast exact power flow (default)")
    solve.add_argument("--ev-power", type=_ev_power, action="append", default=[], metavar="BUS=MW",
                       help="aggregator power at a MATPOWER bus, MW, + charges (repeatable; summed per bus)")
    solve.add_argument("--curtailment-penalty", type=float, default=None, metavar="PER_MW",
                       help="ipopt only: let the OPF curtail aggregator power at this cost per MW")
    solve.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    solve.set_defaults(func=run_solve)

    serve = grid_sub.add_parser(
        "serve",
        help="run the grid service (gRPC): the world clock of a distributed run",
        description="Serve the grid over gRPC: per-slot barrier, one batched solve per slot, broadcasts.",
    )
    from grid.serve_options import add_serve_arguments  # the options grid.spawn's serve_command writes, in one place

    add_serve_arguments(serve)
    serve.set_defaults(func=run_serve)

    token = grid_sub.add_parser("token", help="print an EV's credential for a grid secret")
    token.add_argument("--secret-file", type=Path, required=True)
    token.add_argument("--ev-id", required=True)
    token.set_defaults(func=run_token)


def run_solve(args: argparse.Namespace) -> int:
    from grid.physics import sweep
    from grid.physics.network import NetworkError, load_case

    try:
        net = load_case(args.case)
        p = np.zeros(net.n_bus)
        if args.ev_power:
            buses = [b for b, _ in args.ev_power]
            np.add.at(p, net.index_of(buses), [mw for _, mw in args.ev_power])
        sweep.check_injections(net, p)
    except (NetworkError, ValueError) as exc:
        print(f"fedv2g grid solve: error: {exc}", file=sys.stderr)
        return 2

    if args.solver == "ipopt":
        try:
            from grid.physics.opf import AcOpf, OpfError
        except ImportError as exc:
            print(f"fedv2g grid solve: error: {exc}", file=sys.stderr)
            return 2

        try:
            sol = AcOpf(net, curtailment_penalty=args.curtailment_penalty).solve(p)
        except (OpfError, ValueError) as exc:
            print(f"fedv2g grid solve: error: {exc}", file=sys.stderr)
            return 2
        out = {
            "status": sol.status, "p_sub_mw": sol.p_sub_mw, "q_sub_mvar": sol.q_sub_mvar,
            "loss_mw": sol.loss_mw, "v_min_pu": sol.v_min_pu, "v_max_pu": sol.v_max_pu,
            "solve_ms": sol.solve_ms, "curtailment_mw": float(sol.curtailment_mw.sum()),
            "violations": [v.as_dict() for v in sol.violations], "message": sol.message,
        }
    else:
        if args.curtailment_penalty is not None:
            print("fedv2g grid solve: error: --curtailment-penalty needs --solver ipopt", file=sys.stderr)
            return 2
        t0 = time.perf_counter()
        res = sweep.solve(net, p)
        solve_ms = (time.perf_counter() - t0) * 1e3
        violations = res.violations(0)
        status = "no_solution" if not res.converged[0] else ("limits_violated" if violations else "optimal")
        out = {
            "status": status, "p_sub_mw": float(res.p_sub_mw[0]), "q_sub_mvar": float(res.q_sub_mvar[0]),
            "loss_mw": float(res.loss_mw[0]), "v_min_pu": float(res.v_min_pu[0]),
            "v_max_pu": float(res.v_max_pu[0]), "solve_ms": solve_ms, "iterations": res.iterations,
            "violations": [v.as_dict() for v in violations],
            "message": "; ".join(str(v) for v in violations[:3]),
        }
    out = {"case": net.name, "solver": args.solver, "ev_power_mw": float(p.sum()), **out}
    if args.json:
        print(json.dumps(_finite_or_null(out), allow_nan=False))
    else:
        _print_table(out)
    return 0 if out["status"] == "optimal" else 1


def _finite_or_null(value: object) -> object:
    """Strict JSON has no NaN: an unsolved quantity is null."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_or_null(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite_or_null(v) for v in value]
    return value


def _print_table(out: dict[str, object]) -> None:
    rows = [
        ("case", out["case"]), ("solver", out["solver"]), ("status", out["status"]),
        ("EV power (MW)", out["ev_power_mw"]), ("substation P (MW)", out["p_sub_mw"]),
        ("substation Q (MVAr)", out["q_sub_mvar"]), ("losses (MW)", out["loss_mw"]),
        ("min |V| (pu)", out["v_min_pu"]), ("max |V| (pu)", out["v_max_pu"]), ("solve (ms)", out["solve_ms"]),
    ]
    if "curtailment_mw" in out:
        rows.append(("curtailed (MW)", out["curtailment_mw"]))
    for name, value in rows:
        text = f"{value:.6f}" if isinstance(value, float) else str(value)
        print(f"{name:<22}{text}")
    for v in out["violations"][:10]:  # type: ignore[index]
        print(f"  violated: {v['where']}: {v['kind']} value {v['value']:.6g} limit {v['limit']:.6g}")


def run_serve(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from common.ev_world.scenarios import OneDay
    from grid.bootstrap import read_secret, serve, stop_with_parent
    from grid.price_schedule import PriceSchedule
    from grid.serve_options import serve_settings

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        config, world_cfg = serve_settings(args)
        n_days = -(-args.slots // 24)
        prices = PriceSchedule(world_cfg.prices, config.seed, OneDay(args.split, n_days=n_days))
        if args.secret_file is None and not args.insecure:
            raise ValueError("the grid needs per-EV credentials: give --secret-file (a file of at least 16 random "
                             "bytes), or --insecure to serve without them")
        if args.secret_file is not None and args.insecure:
            raise ValueError("--secret-file and --insecure contradict each other")
        secret = read_secret(args.secret_file)
        tls = None
        if args.tls_client_ca and not (args.tls_cert and args.tls_key):
            raise ValueError("--tls-client-ca (mTLS) needs --tls-cert and --tls-key: client certificates "
                             "are checked over TLS")
        if args.tls_cert or args.tls_key:
            if not (args.tls_cert and args.tls_key):
                raise ValueError("TLS needs both --tls-cert and --tls-key")
            ca = args.tls_client_ca.read_bytes() if args.tls_client_ca else None
            tls = (args.tls_key.read_bytes(), args.tls_cert.read_bytes(), ca)
    except (ValidationError, ValueError, OSError) as exc:
        print(f"fedv2g grid serve: error: {exc}", file=sys.stderr)
        return 2
    grid_log = logging.getLogger("fedv2g.grid")
    grid_log.info("prices: %s", prices.prices.report.summary())
    if args.restart_marker is not None:
        if args.restart_marker.exists():
            where = (f"; it opens episode {config.first_episode} or {config.first_episode + config.episodes_per_round}"
                     " first" if config.first_episode is not None else "")
            grid_log.warning("started again (%s exists): serving as a resumed run's grid%s", args.restart_marker, where)
        try:
            args.restart_marker.parent.mkdir(parents=True, exist_ok=True)
            args.restart_marker.touch()
        except OSError as exc:
            print(f"fedv2g grid serve: error: --restart-marker: {exc}", file=sys.stderr)
            return 2
    if args.parent_pid is not None:
        stop_with_parent(args.parent_pid)
    try:  # the case is read and the port bound inside serve: a bad case or a taken port ends here
        asyncio.run(serve(config, host=args.host, port=args.port, secret=secret, prices=prices, tls=tls))
    except (ValueError, OSError, ImportError) as exc:  # ImportError: --solver ipopt without the opf extra
        print(f"fedv2g grid serve: error: {exc}", file=sys.stderr)
        return 2
    return 0


def run_token(args: argparse.Namespace) -> int:
    from grid.bootstrap import read_secret
    from grid.membership import ev_token

    try:
        secret = read_secret(args.secret_file)
    except (ValueError, OSError) as exc:
        print(f"fedv2g grid token: error: {exc}", file=sys.stderr)
        return 2
    assert secret is not None
    print(ev_token(secret, args.ev_id))
    return 0
