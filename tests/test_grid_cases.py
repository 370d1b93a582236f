"""Network data: MATPOWER cases load with the right units, topology and charging stations."""

from __future__ import annotations

import numpy as np
import pytest

from grid.physics import sweep
from grid.physics.network import load_case


def test_case74ds_units_and_totals(net74):
    # The file gives kW/kVAr and ohms: 6617 kW / 4447 kVAr in all; Zbase = 11 kV^2 / 1 MVA = 121 ohm.
    assert net74.base_mva == 1.0
    assert net74.pd_pu.sum() == pytest.approx(6.617, abs=1e-12)
    assert net74.qd_pu.sum() == pytest.approx(4.447, abs=1e-12)
    k = int(np.flatnonzero(net74.bus_ids == 2)[0]) - 1  # branch 1-2 feeds bus 2
    assert net74.r_pu[k] == pytest.approx(0.0578 / 121)
    assert net74.x_pu[k] == pytest.approx(0.0438 / 121)
    assert net74.n_bus == 74 and len(net74.r_pu) == 73
    assert net74.bus_ids[0] == 1 and net74.parent[0] == -1


def test_case33bw_tie_lines_are_open():
    net = load_case("case33bw")
    assert net.n_bus == 33 and len(net.r_pu) == 32  # 37 branches listed, 5 tie lines open
    assert not any({21, 8} == set(e) for e in net.branch_ends.tolist())
    # base MVA 10: 3715 kW total load is 0.3715 pu
    assert net.pd_pu.sum() * net.base_mva == pytest.approx(3.715, abs=1e-9)


def test_case69_loads():
    net = load_case("case69")
    assert net.n_bus == 69
    assert net.pd_pu.sum() * net.base_mva == pytest.approx(3.8021, abs=1e-9)


def test_parents_come_before_children(networks):
    for net in networks.values():
        assert np.all(net.parent[1:] < np.arange(1, net.n_bus))


def test_stations_on_the_papers_odd_buses(net74):
    # The paper numbers the substation 0, so its odd buses are MATPOWER 2, 4, ..., 74.
    assert net74.station_bus_ids.tolist() == list(range(2, 75, 2))
    odd = load_case("case74ds", station_rule="matpower-odd")
    assert odd.station_bus_ids.tolist() == list(range(3, 75, 2))


@pytest.mark.parametrize(
    ("name", "p_sub", "loss", "v_min"),
    [("case74ds", 6.7621, 0.1451, 0.9537), ("case33bw", 3.9177, 0.2027, 0.9131), ("case69", 4.0271, 0.2250, 0.9092)],
)
def test_base_load_sweep(name, p_sub, loss, v_min):
    res = sweep.solve(load_case(name), np.zeros(load_case(name).n_bus))
    assert res.converged[0]
    assert res.p_sub_mw[0] == pytest.approx(p_sub, abs=1e-4)
    assert res.loss_mw[0] == pytest.approx(loss, abs=1e-4)
    assert res.v_min_pu[0] == pytest.approx(v_min, abs=1e-4)


def test_base_load_ipopt(net74):
    from grid.physics.opf import AcOpf

    sol = AcOpf(net74).solve(np.zeros(net74.n_bus)).require_optimal()
    assert sol.p_sub_mw == pytest.approx(6.7621, abs=1e-4)
    assert sol.loss_mw == pytest.approx(0.1451, abs=1e-4)
    assert sol.v_min_pu == pytest.approx(0.9537, abs=1e-4)
