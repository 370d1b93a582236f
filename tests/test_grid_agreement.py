"""The fast power flow and the Ipopt OPF agree on every case under random EV injections."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from grid.physics import sweep
from grid.physics.network import load_case
from grid.physics.opf import AcOpf

CASES = ("case74ds", "case33bw", "case69")
_OPF: dict[str, AcOpf] = {}


def _opf(name: str) -> AcOpf:
    if name not in _OPF:
        _OPF[name] = AcOpf(load_case(name))
    return _OPF[name]


@st.composite
def injections(draw, name):
    net = _opf(name).network
    stations = net.station_bus_ids
    n_ev = draw(st.integers(1, 30))
    buses = draw(st.lists(st.sampled_from(stations.tolist()), min_size=n_ev, max_size=n_ev))
    # EV powers as the paper's: a in [-0.2, 1], 30 kWh battery, eta 0.98 -> [-5.9, 30.6] kW each,
    # scaled up to 20x so that heavy slots (and voltage near its bound) are covered too.
    scale = draw(st.sampled_from([1.0, 5.0, 20.0]))
    a = draw(st.lists(st.floats(-0.2, 1.0, allow_nan=False), min_size=n_ev, max_size=n_ev))
    p = np.zeros(net.n_bus)
    mw = np.where(np.array(a) > 0, np.array(a) * 0.03 / 0.98, np.array(a) * 0.03 * 0.98) * scale
    np.add.at(p, net.index_of(buses), mw)
    return p


@pytest.mark.parametrize("name", CASES)
def test_sweep_equals_ipopt(name):
    @settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
    @given(p=injections(name))
    def check(p):
        opf = _opf(name)
        net = opf.network
        pf = sweep.solve(net, p)
        sol = opf.solve(p)
        if pf.feasible()[0]:
            sol.require_optimal()
            assert abs(sol.p_sub_mw - pf.p_sub_mw[0]) <= 1e-6
            assert abs(sol.loss_mw - pf.loss_mw[0]) <= 1e-6
            assert np.abs(sol.v_pu - pf.v_pu[0]).max() <= 1e-6
        else:  # both must refuse, and name the same first limit
            assert sol.status == "infeasible"
            assert sol.violations[0] == pf.violations(0)[0]

    check()


def test_batched_equals_one_by_one(net74):
    rng = np.random.default_rng(3)
    p = np.zeros((8, net74.n_bus))
    p[:, net74.index_of(net74.station_bus_ids)] = rng.uniform(-0.006, 0.03, (8, 37))
    batch = sweep.solve(net74, p)
    for s in range(8):
        one = sweep.solve(net74, p[s])
        assert abs(one.p_sub_mw[0] - batch.p_sub_mw[s]) < 1e-12
        assert np.abs(one.v_pu[0] - batch.v_pu[s]).max() < 1e-12
