"""Grid benchmark: our solvers against pandapower on the same case, measured side by side.

  sweep (one scenario), sweep (one slot = 31 scenarios), our Ipopt OPF (re-solve), and
  pandapower's runpp (Newton-Raphson) and runopp (PIPS interior point) on the same network data.

Ratios are peer time / our time; `sweep_vs_runpp` compares per scenario (a slot's 31 power
flows against 31 runpp calls). The last line printed is one JSON object.

    .venv/bin/python -m bench.grid [--case case74ds] [--reps 200]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import warnings

import numpy as np

from common.ev_world.battery import ev_power_mw
from common.ev_world.config import BatteryConfig
from grid.physics import sweep
from grid.physics.cases import read_case
from grid.physics.network import load_case
from grid.physics.opf import AcOpf


def median_ms(fn, reps: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def slot_injections(net, rng: np.random.Generator, n_ev: int = 30) -> np.ndarray:
    """A slot as the fleet solves it: 30 EVs at random stations, rates uniform over the default battery's
    [a_min, a_max], powers by eq. (6)."""
    b = BatteryConfig()
    buses = net.index_of(rng.choice(net.station_bus_ids, n_ev))
    a = rng.uniform(b.a_min, b.a_max, n_ev)
    mw = ev_power_mw(a, b.capacity_mwh, b.eta_c, b.eta_d)
    inj = np.zeros((n_ev + 1, net.n_bus))
    np.add.at(inj[0], buses, mw)
    inj[1 + np.arange(n_ev), buses] = mw
    return inj


def pandapower_net(case_name: str):
    import pandapower as pp
    from pandapower.converter.pypower import from_ppc

    case = read_case(case_name)
    ppc = {"baseMVA": case.base_mva, "bus": case.bus.copy(), "gen": case.gen.copy(),
           "branch": case.branch.copy(), "version": "2"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pnet = from_ppc(ppc, f_hz=50, validate_conversion=False)
    pnet.ext_grid["max_p_mw"], pnet.ext_grid["min_p_mw"] = 100.0, -100.0
    pnet.ext_grid["max_q_mvar"], pnet.ext_grid["min_q_mvar"] = 100.0, -100.0
    pnet.bus["max_vm_pu"], pnet.bus["min_vm_pu"] = 1.1, 0.9
    # The converter rates unrated lines 99999 kA, which sends PIPS astray; 1 kA (19 MVA at 11 kV)
    # is far above any flow here and leaves the problem as ours: no binding line limit.
    pnet.line["max_i_ka"] = 1.0
    pp.create_poly_cost(pnet, 0, "ext_grid", cp1_eur_per_mw=1.0)  # minimise substation power, as (9a)
    return pp, pnet


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--case", default="case74ds")
    parser.add_argument("--reps", type=int, default=200)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    net = load_case(args.case)
    base = sweep.solve(net, np.zeros(net.n_bus))
    warm = (base.v_pu[0] ** 2, base.l_pu[0])
    slots = [slot_injections(net, rng) for _ in range(64)]
    it = iter(range(10**9))

    sweep_one_ms = median_ms(lambda: sweep.solve(net, slots[next(it) % 64][0], warm_start=warm), args.reps)
    sweep_slot_ms = median_ms(lambda: sweep.solve(net, slots[next(it) % 64], warm_start=warm), args.reps)

    opf = AcOpf(net)
    ipopt_reps = max(10, args.reps // 5)
    ipopt_ms = median_ms(lambda: opf.solve(slots[next(it) % 64][0]).require_optimal(), ipopt_reps)

    # Check the two agree on what we timed before we compare their speed.
    sol = opf.solve(slots[0][0]).require_optimal()
    pf = sweep.solve(net, slots[0][0])
    agree_mw = abs(sol.p_sub_mw - pf.p_sub_mw[0])

    pp, pnet = pandapower_net(args.case)
    ev_load = pp.create_loads(pnet, buses=pnet.bus.index.to_numpy(), p_mw=0.0)

    def set_pp(inj_row: np.ndarray) -> None:
        # pandapower buses follow the case's bus order; ours are in BFS order.
        by_case_row = np.zeros(net.n_bus)
        by_case_row[np.argsort(np.argsort(net.bus_ids))] = inj_row
        pnet.load.loc[ev_load, "p_mw"] = by_case_row

    set_pp(slots[0][0])
    pp.runpp(pnet, algorithm="nr", tolerance_mva=1e-10)
    pp_agree_mw = abs(float(pnet.res_ext_grid.p_mw.sum()) - pf.p_sub_mw[0])

    def runpp() -> None:
        set_pp(slots[next(it) % 64][0])
        pp.runpp(pnet, algorithm="nr", tolerance_mva=1e-10)

    def runopp() -> None:
        set_pp(slots[next(it) % 64][0])
        pp.runopp(pnet, verbose=False)

    runpp_ms = median_ms(runpp, max(20, args.reps // 4))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runopp_ms = median_ms(runopp, max(10, args.reps // 10))

    n_scen = slots[0].shape[0]
    out = {
        "case": args.case,
        "scenarios_per_slot": n_scen,
        "sweep_one_ms": round(sweep_one_ms, 4),
        "sweep_slot_ms": round(sweep_slot_ms, 4),
        "ipopt_ms": round(ipopt_ms, 2),
        "runpp_ms": round(runpp_ms, 2),
        "runopp_ms": round(runopp_ms, 2),
        "sweep_vs_runpp": round(runpp_ms / (sweep_slot_ms / n_scen), 1),
        "sweep_one_vs_runpp": round(runpp_ms / sweep_one_ms, 1),
        "ipopt_vs_runopp": round(runopp_ms / ipopt_ms, 2),
        "agree_ipopt_sweep_mw": agree_mw,
        "agree_pandapower_sweep_mw": pp_agree_mw,
    }
    print(f"{'solver':<28}{'median ms':>12}")
    for name, key in (("sweep, 1 scenario", "sweep_one_ms"), (f"sweep, 1 slot ({n_scen})", "sweep_slot_ms"),
                      ("ipopt OPF re-solve", "ipopt_ms"), ("pandapower runpp (NR)", "runpp_ms"),
                      ("pandapower runopp (PIPS)", "runopp_ms")):
        print(f"{name:<28}{out[key]:>12.4f}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
