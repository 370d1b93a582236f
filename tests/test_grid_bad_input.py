"""Bad input to the grid gets a clear error that names the offending thing."""

from __future__ import annotations

import numpy as np
import pytest
from grid_helpers import add_branch_row, edited_case, set_bus_field

from grid.physics import sweep
from grid.physics.cases import BUS_TYPE
from grid.physics.network import NetworkError, load_case
from grid.physics.power_change import PowerChange


def test_unknown_case():
    with pytest.raises(NetworkError, match=r"unknown case 'case74dz'.*similar: case74ds"):
        load_case("case74dz")


def test_missing_case_file(tmp_path):
    with pytest.raises(NetworkError, match="does not exist"):
        load_case(str(tmp_path / "nope.m"))


def test_loop_names_the_branch(tmp_path):
    path = edited_case(tmp_path, "case74ds", "loop74", lambda t: add_branch_row(
        t, "10\t30\t0.05\t0.04\t0\t0\t0\t0\t0\t0\t1\t-360\t360;"))
    with pytest.raises(NetworkError, match=r"branch .* closes a loop; the network is not radial"):
        load_case(str(path))


def test_closed_tie_line_is_a_loop(tmp_path):
    # case33bw's tie line 21-8 switched in makes a mesh.
    path = edited_case(tmp_path, "case33bw", "mesh33", lambda t: t.replace(
        "21\t8\t2.0000\t2.0000\t0\t0\t0\t0\t0\t0\t0", "21\t8\t2.0000\t2.0000\t0\t0\t0\t0\t0\t0\t1"))
    with pytest.raises(NetworkError, match=r"branch 21-8 closes a loop"):
        load_case(str(path))


def test_two_slack_buses(tmp_path):
    path = edited_case(tmp_path, "case74ds", "twoslack", lambda t: set_bus_field(t, 40, BUS_TYPE, 3))
    with pytest.raises(NetworkError, match=r"exactly one slack bus .* found \[1, 40\]"):
        load_case(str(path))


def test_islanded_bus(tmp_path):
    lonely_bus = "\t75\t1\t10\t5\t0\t0\t1\t1\t0\t11\t1\t1.1\t0.9;"
    add = lambda t: t.replace("mpc.bus = [", "mpc.bus = [\n" + lonely_bus, 1)  # noqa: E731
    path = edited_case(tmp_path, "case74ds", "island", add)
    with pytest.raises(NetworkError, match=r"bus 75 is not connected to the substation"):
        load_case(str(path))


def test_branch_to_missing_bus(tmp_path):
    path = edited_case(tmp_path, "case74ds", "dangling", lambda t: add_branch_row(
        t, "74\t99\t0.05\t0.04\t0\t0\t0\t0\t0\t0\t1\t-360\t360;"))
    with pytest.raises(NetworkError, match=r"branch 74-99 ends at bus 99, which does not exist"):
        load_case(str(path))


def test_bus_that_does_not_exist(net74):
    with pytest.raises(NetworkError, match=r"bus 75 does not exist in case74ds \(buses are 1..74\)"):
        net74.index_of([3, 75])


def test_ev_at_a_bus_without_station(net74):
    with pytest.raises(NetworkError, match=r"bus 3 of case74ds has no charging station"):
        PowerChange(net74).evaluate(np.array([2, 3]), np.array([0.01, 0.01]))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_or_infinite_power(net74, bad):
    p = np.zeros(net74.n_bus)
    p[5] = bad
    with pytest.raises(ValueError, match=rf"bus {int(net74.bus_ids[5])} .* is {bad}; powers must be finite"):
        sweep.solve(net74, p)
    with pytest.raises(ValueError, match="powers must be finite"):
        PowerChange(net74).evaluate(np.array([2, 4]), np.array([0.01, bad]))


def test_wrong_shape(net74):
    with pytest.raises(ValueError, match=r"shape \(scenarios, 74\)"):
        sweep.solve(net74, np.zeros(73))
    with pytest.raises(ValueError, match="axis of 2 EVs"):
        PowerChange(net74).evaluate(np.array([2, 4]), np.zeros(3))


def test_power_past_the_voltage_limit_is_named(net74):
    p = np.zeros(net74.n_bus)
    p[net74.index_of([40])] = 8.0  # far more than the feeder can carry within 0.9 pu
    res = sweep.solve(net74, p)
    assert res.converged[0] and not res.feasible()[0]
    worst = res.violations(0)[0]
    assert worst.kind == "v_min" and worst.where == "bus 57" and worst.limit == 0.9
    assert worst.value == pytest.approx(0.8164, abs=1e-4)


def test_power_past_collapse_is_no_solution(net74):
    p = np.zeros((2, net74.n_bus))
    p[1, net74.index_of([40])] = 800.0
    res = sweep.solve(net74, p)
    assert res.converged.tolist() == [True, False]  # the good scenario is still solved
    assert np.isnan(res.p_sub_mw[1]) and res.p_sub_mw[0] == pytest.approx(6.7621, abs=1e-4)
    assert res.violations(1)[0].kind == "no_solution"


def test_transformer_is_refused(tmp_path):
    from grid_helpers import set_branch_field

    from grid.physics.cases import TAP

    path = edited_case(tmp_path, "case74ds", "tap", lambda t: set_branch_field(t, 5, 6, TAP, 1.05))
    with pytest.raises(NetworkError, match=r"branch 5-6 is a transformer"):
        load_case(str(path))
