"""Each equation family of the branch-flow model, checked on solutions of both solvers.

The residuals are computed here bus by bus, independently of the solvers' vectorised code.
"""

from __future__ import annotations

import numpy as np
import pytest
from grid_helpers import edited_case, set_branch_field, set_bus_field

from grid.physics import sweep
from grid.physics.cases import BR_B, BS, GS, RATE_A, read_case
from grid.physics.limits import branch_receiving_current, branch_sending_current
from grid.physics.network import load_case
from grid.physics.opf import AcOpf


def _random_injection(net, rng, scale=0.5):
    p = np.zeros(net.n_bus)
    idx = net.index_of(net.station_bus_ids)
    p[idx] = rng.uniform(-0.2, 1.0, len(idx)) * scale * net.pd_pu.sum() * net.base_mva / len(idx)
    return p


def _residuals(net, p_agg_pu, P, Q, l, v2):
    """Largest residual of (1a), (1b), (2), (3) for one solution (per unit)."""
    kids = [[] for _ in range(net.n_bus)]
    for j in range(1, net.n_bus):
        kids[net.parent[j]].append(j)
    res = {"1a": 0.0, "1b": 0.0, "2": 0.0, "3": 0.0}
    for k in range(net.n_bus - 1):
        j, i = k + 1, net.parent[k + 1]
        out_p = net.pd_pu[j] + p_agg_pu[j] + net.gsh_pu[j] * v2[j] + sum(P[c - 1] for c in kids[j])
        out_q = net.qd_pu[j] - net.bsh_pu[j] * v2[j] + sum(Q[c - 1] for c in kids[j])
        res["1a"] = max(res["1a"], abs(P[k] - net.r_pu[k] * l[k] - out_p))
        res["1b"] = max(res["1b"], abs(Q[k] - net.x_pu[k] * l[k] - out_q))
        res["2"] = max(res["2"], abs(l[k] - (P[k] ** 2 + Q[k] ** 2) / v2[i]))
        drop = 2 * (net.r_pu[k] * P[k] + net.x_pu[k] * Q[k]) - (net.r_pu[k] ** 2 + net.x_pu[k] ** 2) * l[k]
        res["3"] = max(res["3"], abs(v2[i] - v2[j] - drop))
    return res


@pytest.mark.parametrize("name", ["case74ds", "case33bw", "case69"])
def test_sweep_solution_satisfies_1_to_3(name):
    net = load_case(name)
    p = _random_injection(net, np.random.default_rng(1))
    r = sweep.solve(net, p)
    res = _residuals(net, p / net.base_mva, r.p_branch_pu[0], r.q_branch_pu[0], r.l_pu[0], r.v_pu[0] ** 2)
    assert max(res.values()) < 1e-10, res
    # p_sub = loads + EVs + losses (active power is conserved; no shunt conductance here)
    assert r.p_sub_mw[0] == pytest.approx((net.pd_pu.sum() * net.base_mva + p.sum() + r.loss_mw[0]), abs=1e-12)


def test_ipopt_solution_satisfies_1_to_3(net74):
    import pyomo.environ as pe

    p = _random_injection(net74, np.random.default_rng(2))
    opf = AcOpf(net74)
    opf.solve(p).require_optimal()
    m = opf.model
    P = np.array([pe.value(m.P[k]) for k in m.BRANCH])
    Q = np.array([pe.value(m.Q[k]) for k in m.BRANCH])
    l = np.array([pe.value(m.l[k]) for k in m.BRANCH])
    v2 = np.array([pe.value(m.v[j]) for j in m.BUS])
    res = _residuals(net74, p / net74.base_mva, P, Q, l, v2)
    assert max(res.values()) < 1e-8, res


def _charging_case(tmp_path):
    """case74ds with line charging on a few branches and bus shunts: exercises b, Gs and Bs."""

    def edit(text):
        for f, t, b in ((1, 2, 0.02), (10, 11, 0.01), (30, 31, 0.015), (1, 71, 0.01)):
            text = set_branch_field(text, f, t, BR_B, b)
        text = set_bus_field(text, 20, BS, 0.05)  # MVAr at 1 pu (the file converts only Pd, Qd)
        text = set_bus_field(text, 60, GS, 0.005)
        return text

    return edited_case(tmp_path, "case74ds", "charging74", edit)


def test_line_charging_and_shunts_agree_with_pandapower(tmp_path):
    """An independent AC solver (pandapower Newton-Raphson) on the same data, line charging included."""
    pp = pytest.importorskip("pandapower")
    from pandapower.converter.pypower import from_ppc

    path = _charging_case(tmp_path)
    case = read_case(path)
    net = load_case(str(path))
    # Give pandapower exactly the arrays we solve (already in MW / per unit).
    ppc = {"baseMVA": case.base_mva, "bus": case.bus.copy(), "gen": case.gen.copy(), "branch": case.branch.copy(),
           "version": "2"}
    pnet = from_ppc(ppc, f_hz=50, validate_conversion=False)
    pp.runpp(pnet, algorithm="nr", tolerance_mva=1e-11, calculate_voltage_angles=True, init="flat")
    res = sweep.solve(net, np.zeros(net.n_bus))
    order = np.argsort(net.bus_ids)
    vm_ours = res.v_pu[0][order]
    assert np.abs(vm_ours - pnet.res_bus.vm_pu.to_numpy()).max() < 1e-8
    assert res.p_sub_mw[0] == pytest.approx(float(pnet.res_ext_grid.p_mw.sum()), abs=1e-8)
    assert res.q_sub_mvar[0] == pytest.approx(float(pnet.res_ext_grid.q_mvar.sum()), abs=1e-8)
    opf = AcOpf(net).solve(np.zeros(net.n_bus)).require_optimal()
    assert opf.p_sub_mw == pytest.approx(res.p_sub_mw[0], abs=1e-6)
    assert np.abs(opf.v_pu - res.v_pu[0]).max() < 1e-6


def _rated_case(tmp_path, rate_mva):
    return edited_case(tmp_path, "case74ds", "rated74", lambda t: set_branch_field(t, 1, 2, RATE_A, rate_mva))


def test_branch_capacity_4a_4b(tmp_path):
    # Branch 1-2 carries the whole feeder but the 1-71 lateral: about 3.99 MVA at base load.
    net = load_case(str(_rated_case(tmp_path, 4.2)))
    base = sweep.solve(net, np.zeros(net.n_bus))
    assert base.feasible()[0] and not base.violations(0)
    p = np.zeros(net.n_bus)
    p[net.index_of([20])] = 1.0
    res = sweep.solve(net, p)
    names = {(v.kind, v.where) for v in res.violations(0)}
    assert ("branch_sending", "branch 1-2") in names and ("branch_receiving", "branch 1-2") in names
    v2 = res.v_pu[0] ** 2
    k = int(np.flatnonzero(net.bus_ids == 2)[0]) - 1
    # with b = 0 both ends carry the series current: (4a) and (4b) reduce to l <= l_max
    assert branch_sending_current(net, v2, res.q_branch_pu[0], res.l_pu[0])[k] == pytest.approx(res.l_pu[0][k])
    assert branch_receiving_current(net, v2, res.q_branch_pu[0], res.l_pu[0])[k] == pytest.approx(res.l_pu[0][k])

    sol = AcOpf(net).solve(p)
    assert sol.status == "infeasible" and "branch 1-2" in sol.message and "(4a)" in sol.message
    curtailing = AcOpf(net, curtailment_penalty=1e3).solve(p).require_optimal()
    assert 0 < curtailing.curtailment_mw.sum() < 1.0
    check = sweep.solve(net, p - curtailing.curtailment_mw)
    assert check.l_pu[0][k] <= net.l_max_pu[k] + 1e-6  # dl/dP ~ 8 here: 1e-6 in l is ~1e-7 MW
    assert check.p_sub_mw[0] == pytest.approx(curtailing.p_sub_mw, abs=1e-6)


def test_voltage_bound_curtailment(net74):
    p = np.zeros(net74.n_bus)
    p[net74.index_of([40])] = 8.0
    assert AcOpf(net74).solve(p).status == "infeasible"
    sol = AcOpf(net74, curtailment_penalty=1e3).solve(p).require_optimal()
    assert sol.v_min_pu == pytest.approx(0.9, abs=1e-7)  # curtailed exactly down to the bound
    assert sol.curtailment_mw[net74.index_of([40])[0]] == pytest.approx(sol.curtailment_mw.sum())
    # no curtailment when nothing binds
    p[net74.index_of([40])] = 0.5
    assert AcOpf(net74, curtailment_penalty=1e3).solve(p).require_optimal().curtailment_mw.sum() < 1e-7
