"""The substation power change g_t of all EVs and each EV's own counterfactual g_i,t (eq. (15)).

One slot is N + 1 power flows (all EVs, then each EV alone) against a cached no-EV base case;
they are solved in one batched call, and several slots can be stacked on a leading axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from grid.physics import sweep
from grid.physics.limits import Violation
from grid.physics.network import RadialNetwork

SolverName = Literal["sweep", "ipopt"]


class InfeasibleSlotError(RuntimeError):
    """The grid has no operating point for the requested EV powers (and no curtailment was allowed)."""

    def __init__(self, message: str, violations: list[Violation]):
        super().__init__(message)
        self.violations = violations


@dataclass(frozen=True)
class PowerChangeResult:
    """g_t and g_i,t in MW for every slot of a (...,)-shaped batch, plus the all-EV scenario's voltages."""

    g_mw: np.ndarray  # (...,) eq. (15): P_sub(P_agg) - P_sub(0)
    g_i_mw: np.ndarray  # (..., N) P_sub(only EV i) - P_sub(0)
    p_sub_mw: np.ndarray  # (...,) substation power with all EVs
    v_min_pu: np.ndarray  # (...,)
    v_max_pu: np.ndarray  # (...,)
    feasible: np.ndarray  # (...,) bool: the all-EV scenario keeps every limit
    violations: dict[int, list[Violation]] = field(default_factory=dict)  # flat slot index -> broken limits


@dataclass
class PowerChange:
    """Evaluates eq. (15) for the EVs of one network; the no-EV base case is solved once."""

    network: RadialNetwork
    solver: SolverName = "sweep"

    def __post_init__(self) -> None:
        base = sweep.solve(self.network, np.zeros(self.network.n_bus))
        if not base.converged[0]:
            raise InfeasibleSlotError(f"{self.network.name}: the base case has no power-flow solution", [])
        self.base = base
        self.p_sub0_mw = float(base.p_sub_mw[0])
        self._warm = (base.v_pu[0] ** 2, base.l_pu[0])
        self._opf = None
        if self.solver == "ipopt":
            from grid.physics.opf import AcOpf  # Pyomo is imported only when asked for

            self._opf = AcOpf(self.network)
            self.p_sub0_mw = self._opf.solve(np.zeros(self.network.n_bus)).require_optimal().p_sub_mw
        elif self.solver != "sweep":
            raise ValueError(f"solver must be 'sweep' or 'ipopt', got {self.solver!r}")

    def evaluate(self, ev_bus_ids: np.ndarray, ev_power_mw: np.ndarray) -> PowerChangeResult:
        """g_t (15) and every g_i,t for EVs at `ev_bus_ids` drawing `ev_power_mw` (..., N) MW.

        `ev_bus_ids` is (N,) when the EVs stay put, or the shape of `ev_power_mw` when an EV's
        station changes from slot to slot (home, office). Positive power charges the EV (G2V,
        drawn from the grid); negative discharges it (V2G).
        """
        net = self.network
        power = np.asarray(ev_power_mw, dtype=float)
        buses = np.asarray(ev_bus_ids)
        n_ev = buses.shape[-1] if buses.ndim else 0
        if power.ndim == 0 or power.shape[-1] != n_ev:
            raise ValueError(f"ev_power_mw must end in an axis of {n_ev} EVs, got shape {power.shape}")
        if buses.ndim > 1 and buses.shape != power.shape:
            raise ValueError(f"ev_bus_ids must have shape ({n_ev},) or {power.shape}, got {buses.shape}")
        if not np.all(np.isfinite(power)):
            i = int(np.argwhere(~np.isfinite(power))[0][-1])
            raise ValueError(f"EV {i} power is {power.reshape(-1, n_ev)[:, i]}; powers must be finite MW")
        bus_idx = net.check_station_buses(buses.reshape(-1)).reshape(buses.shape)
        batch = power.shape[:-1]
        flat = power.reshape(-1, n_ev)
        n_slot = flat.shape[0]
        bus_idx = np.broadcast_to(bus_idx.reshape(-1, n_ev), (n_slot, n_ev))
        # Scenario 0 of each slot: every EV; scenario 1 + i: EV i alone (eq. (7) sums per bus).
        inj = np.zeros((n_slot, n_ev + 1, net.n_bus))
        slots = np.arange(n_slot)[:, None]
        np.add.at(inj[:, 0, :], (slots, bus_idx), flat)
        inj[slots, 1 + np.arange(n_ev)[None, :], bus_idx] = flat
        if self._opf is not None:
            p_sub, v_min, v_max, feasible, violations = self._solve_ipopt(inj)
        else:
            res = sweep.solve(net, inj.reshape(-1, net.n_bus), warm_start=self._warm)
            p_sub = res.p_sub_mw.reshape(n_slot, n_ev + 1)
            v_min = res.v_min_pu.reshape(n_slot, n_ev + 1)[:, 0]
            v_max = res.v_max_pu.reshape(n_slot, n_ev + 1)[:, 0]
            feasible = res.feasible().reshape(n_slot, n_ev + 1)[:, 0]
            violations = {s: res.violations(s * (n_ev + 1)) for s in np.flatnonzero(~feasible)}
        g = p_sub - self.p_sub0_mw
        return PowerChangeResult(
            g_mw=g[:, 0].reshape(batch),
            g_i_mw=g[:, 1:].reshape(*batch, n_ev),
            p_sub_mw=p_sub[:, 0].reshape(batch),
            v_min_pu=v_min.reshape(batch),
            v_max_pu=v_max.reshape(batch),
            feasible=feasible.reshape(batch),
            violations={int(k): v for k, v in violations.items()},
        )

    def _solve_ipopt(self, inj: np.ndarray) -> tuple[np.ndarray, ...]:
        assert self._opf is not None
        n_slot, n_scen, _ = inj.shape
        p_sub = np.empty((n_slot, n_scen))
        v_min, v_max = np.empty(n_slot), np.empty(n_slot)
        feasible = np.ones(n_slot, dtype=bool)
        violations: dict[int, list[Violation]] = {}
        for s in range(n_slot):
            for k in range(n_scen):
                sol = self._opf.solve(inj[s, k])
                p_sub[s, k] = sol.p_sub_mw
                if k == 0:
                    v_min[s], v_max[s] = sol.v_min_pu, sol.v_max_pu
                    if sol.status != "optimal":
                        feasible[s] = False
                        violations[s] = sol.violations
        return p_sub, v_min, v_max, feasible, violations
