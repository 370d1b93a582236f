"""g_t and g_i,t (eq. (15)) in one batched call."""

from __future__ import annotations

import numpy as np
import pytest

from grid.physics import sweep
from grid.physics.power_change import PowerChange


@pytest.fixture(scope="module")
def pc(net74):
    return PowerChange(net74)


def test_no_ev_power_no_change(pc):
    res = pc.evaluate(np.array([2, 4, 6]), np.zeros(3))
    assert abs(res.g_mw) < 1e-12 and np.abs(res.g_i_mw).max() < 1e-12


def test_g_matches_direct_solves(pc, net74):
    buses = np.array([2, 40, 40, 74])
    power = np.array([0.03, -0.006, 0.02, 0.03])
    res = pc.evaluate(buses, power)
    p_all = np.zeros(net74.n_bus)
    np.add.at(p_all, net74.index_of(buses), power)  # two EVs on bus 40 share its aggregator (7)
    base = sweep.solve(net74, np.zeros(net74.n_bus)).p_sub_mw[0]
    assert res.g_mw == pytest.approx(sweep.solve(net74, p_all).p_sub_mw[0] - base, abs=1e-12)
    for i in range(4):
        alone = np.zeros(net74.n_bus)
        alone[net74.index_of([buses[i]])] = power[i]
        assert res.g_i_mw[i] == pytest.approx(sweep.solve(net74, alone).p_sub_mw[0] - base, abs=1e-12)
    # losses grow with the square of the flow: the whole is more than the sum of its parts
    assert res.g_mw > power.sum()


def test_batch_of_slots(pc):
    rng = np.random.default_rng(0)
    buses = np.arange(2, 62, 2)
    power = rng.uniform(-0.006, 0.03, (24, 30))
    res = pc.evaluate(buses, power)
    assert res.g_mw.shape == (24,) and res.g_i_mw.shape == (24, 30)
    one = pc.evaluate(buses, power[7])
    assert one.g_mw == pytest.approx(res.g_mw[7], abs=1e-12)
    assert np.allclose(one.g_i_mw, res.g_i_mw[7], atol=1e-12)
    assert res.feasible.all() and res.violations == {}


def test_infeasible_slot_is_reported(pc):
    res = pc.evaluate(np.array([40, 50]), np.array([[0.01, 0.01], [4.0, 4.0]]))
    assert res.feasible.tolist() == [True, False]
    assert list(res.violations) == [1] and res.violations[1][0].kind == "v_min"


def test_ipopt_backend_agrees(net74, pc):
    exact = PowerChange(net74, solver="ipopt")
    buses = np.array([2, 20, 40])
    power = np.array([0.03, 0.02, -0.006])
    a, b = pc.evaluate(buses, power), exact.evaluate(buses, power)
    assert abs(a.g_mw - b.g_mw) < 1e-6 and np.abs(a.g_i_mw - b.g_i_mw).max() < 1e-6
