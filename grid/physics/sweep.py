"""Exact, batched power flow of the paper's branch-flow model (the "sweep" solver).

With the loads and EV powers fixed and the substation the only source, the OPF (9) has no freedom
left: its feasible set is the single solution of the branch-flow (DistFlow) equations (1)-(3), and
the OPF reduces to that power flow plus the limit checks (4) and the |V| bounds. This module solves
those equations directly for many scenarios at once (a leading scenario axis):

  backward sweep   P_k = sum_{b below k} (p_b + r_b l_b),  Q_k = sum_{b below k} (q_b + x_b l_b)  (1a)(1b)
  forward sweep    v_j = v_parent - 2 (r P + x Q) + (r^2 + x^2) l                                  (3)
  current update   l = (P^2 + Q^2) / v_parent                                                       (2)

Each sweep over the tree is one dense product with the subtree matrix T (for a 74-bus feeder a
73 x 73 matrix), so a whole slot's N + 1 scenarios cost a handful of small matrix products. The
fixed point converges linearly (losses are a few per cent of the flow, so each pass gains more
than a digit); we iterate to max |change| <= tol (1e-10 by default) in l and v.

Sign convention: P_k, Q_k flow from the parent into the branch feeding bus k + 1; loads and EV
charging (G2V, P_agg > 0) consume. The paper writes (1a)(1b) with the flow direction reversed;
the equations are the same (docs/modeling-choices.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from grid.physics.limits import TOL, Violation, branch_receiving_current, branch_sending_current, find_violations
from grid.physics.network import RadialNetwork


class PowerFlowError(ValueError):
    """Bad input to the power flow (shape, NaN, infinity)."""


@dataclass(frozen=True)
class SweepResult:
    """Power-flow solution for S scenarios; bus arrays in the network's internal order."""

    network: RadialNetwork
    p_sub_mw: np.ndarray  # (S,) substation active power, the OPF objective (9a)
    q_sub_mvar: np.ndarray  # (S,)
    loss_mw: np.ndarray  # (S,) sum of r l over branches
    v_pu: np.ndarray  # (S, n) |V|
    p_branch_pu: np.ndarray  # (S, n-1) sending-end P of the branch feeding bus k+1
    q_branch_pu: np.ndarray  # (S, n-1)
    l_pu: np.ndarray  # (S, n-1) squared current
    converged: np.ndarray  # (S,) bool
    iterations: int

    @property
    def v_min_pu(self) -> np.ndarray:
        return self.v_pu.min(axis=1)

    @property
    def v_max_pu(self) -> np.ndarray:
        return self.v_pu.max(axis=1)

    def violations(self, scenario: int = 0) -> list[Violation]:
        """Limits that scenario breaks: |V| bounds and the branch limits (4a)(4b)."""
        return find_violations(
            self.network,
            self.v_pu[scenario] ** 2,
            self.p_branch_pu[scenario],
            self.q_branch_pu[scenario],
            self.l_pu[scenario],
        )

    def feasible(self) -> np.ndarray:
        """(S,) bool: converged and within every limit (vectorised twin of `violations`)."""
        net = self.network
        v2 = self.v_pu**2
        ok = self.converged.copy()
        v = self.v_pu
        ok &= np.all(v >= net.v_min_pu - TOL, axis=1) & np.all(v <= net.v_max_pu + TOL, axis=1)
        if np.isfinite(net.l_max_pu).any():
            lim = net.l_max_pu + TOL
            ok &= np.all(branch_sending_current(net, v2, self.q_branch_pu, self.l_pu) <= lim, axis=1)
            ok &= np.all(branch_receiving_current(net, v2, self.q_branch_pu, self.l_pu) <= lim, axis=1)
        return ok


def check_injections(network: RadialNetwork, p_agg_mw: np.ndarray) -> np.ndarray:
    """Validate a (S, n) or (n,) array of aggregator powers in MW; returns it as (S, n)."""
    p = np.asarray(p_agg_mw, dtype=float)
    if p.ndim == 1:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != network.n_bus:
        raise PowerFlowError(
            f"p_agg_mw must have shape (scenarios, {network.n_bus}) for {network.name}, got {np.shape(p_agg_mw)}"
        )
    bad = ~np.isfinite(p)
    if bad.any():
        s, j = np.argwhere(bad)[0]
        raise PowerFlowError(
            f"aggregator power at bus {int(network.bus_ids[j])} (scenario {int(s)}) is {p[s, j]}; "
            "powers must be finite numbers in MW"
        )
    return p


def _settled(network: RadialNetwork, pd: np.ndarray, v2: np.ndarray, l: np.ndarray, tol: float) -> np.ndarray:
    """(S,) bool: which scenarios are a fixed point of one more sweep (converged individually)."""
    T, TT, r, x, par = network.subtree, network.subtree_t, network.r_pu, network.x_pu, network.parent[1:]
    P = (pd[:, 1:] + network.gsh_pu[1:] * v2[:, 1:] + r * l) @ TT
    Q = (network.qd_pu[1:] - network.bsh_pu[1:] * v2[:, 1:] + x * l) @ TT
    v2_new = network.v_slack_pu**2 - (2.0 * (r * P + x * Q) - (r * r + x * x) * l) @ T
    l_new = (P * P + Q * Q) / np.concatenate([np.full((len(v2), 1), network.v_slack_pu**2), v2_new], 1)[:, par]
    change = np.maximum(np.abs(l_new - l).max(axis=1), np.abs(v2_new - v2[:, 1:]).max(axis=1))
    return np.all(v2 > 1e-4, axis=1) & np.isfinite(change) & (change <= 10 * tol)


def solve(
    network: RadialNetwork,
    p_agg_mw: np.ndarray,
    *,
    tol: float = 1e-10,
    max_iter: int = 100,
    warm_start: tuple[np.ndarray, np.ndarray] | None = None,
) -> SweepResult:
    """Solve the branch-flow equations for every row of `p_agg_mw` (MW per bus, internal order).

    A scenario with no power-flow solution (too much load for the feeder: voltage collapse) does
    not converge; it is marked `converged = False` with NaN results rather than a number.
    """
    p_agg = check_injections(network, p_agg_mw) / network.base_mva
    n_s, m = p_agg.shape[0], network.n_bus - 1
    T, TT = network.subtree, network.subtree_t
    r, x, par = network.r_pu, network.x_pu, network.parent[1:]
    r2, x2, z2 = 2.0 * r, 2.0 * x, r * r + x * x
    vs2 = network.v_slack_pu**2
    pd = network.pd_pu[None, :] + p_agg
    has_shunt = bool(np.any(network.gsh_pu) or np.any(network.bsh_pu))
    # Start from the no-EV solution when we have it: EV scenarios are small perturbations of it.
    v2 = np.empty((n_s, m + 1))
    v2[:] = vs2 if warm_start is None else warm_start[0]
    l = np.zeros((n_s, m)) if warm_start is None else np.repeat(warm_start[1][None, :], n_s, axis=0)
    # Rows [0, S) hold the active and rows [S, 2S) the reactive quantities, so that one matrix
    # product does the backward sweep of both.
    loads = np.empty((2 * n_s, m))
    lp, lq = loads[:n_s], loads[n_s:]
    iterations, change = 0, np.inf
    with np.errstate(all="ignore"):
        for iterations in range(1, max_iter + 1):  # noqa: B007 - the count is reported
            np.multiply(r, l, out=lp)
            lp += pd[:, 1:]
            np.multiply(x, l, out=lq)
            lq += network.qd_pu[1:]
            if has_shunt:  # constant-admittance shunts see the current voltage
                lp += network.gsh_pu[1:] * v2[:, 1:]
                lq -= network.bsh_pu[1:] * v2[:, 1:]
            PQ = loads @ TT  # (1a)(1b): each branch carries its subtree's loads and losses
            P, Q = PQ[:n_s], PQ[n_s:]
            drop = r2 * P
            drop += x2 * Q
            drop -= z2 * l  # (3) along each branch
            v2_new = np.empty_like(v2)
            v2_new[:, 0] = vs2
            np.subtract(vs2, drop @ T, out=v2_new[:, 1:])  # summed along the path from the root
            l_new = P * P
            l_new += Q * Q
            l_new /= v2_new[:, par]  # (2)
            change = max(float(np.abs(l_new - l).max()), float(np.abs(v2_new - v2).max()))
            v2, l = v2_new, l_new
            if not change > tol:  # also stops on NaN: divergence is judged below
                break
        # A scenario converged if it stopped moving and kept a positive voltage everywhere;
        # one that collapses sends v towards zero or below and its l to infinity.
        converged = np.all(v2 > 1e-4, axis=1) & np.all(np.isfinite(l), axis=1) & (change <= tol)
        if not converged.all():
            # Scenarios that converged may sit beside one that diverges: judge each by its own
            # change over one more pass.
            converged = _settled(network, pd, v2, l, tol)
        p_bus = pd[:, 1:] + network.gsh_pu[1:] * v2[:, 1:]
        q_bus = network.qd_pu[1:] - network.bsh_pu[1:] * v2[:, 1:]
        P = (p_bus + r * l) @ TT
        Q = (q_bus + x * l) @ TT
        root = par == 0
        p_sub = P[:, root].sum(axis=1) + pd[:, 0] + network.gsh_pu[0] * vs2
        q_sub = Q[:, root].sum(axis=1) + network.qd_pu[0] - network.bsh_pu[0] * vs2
        loss = (l * r).sum(axis=1)
        v = np.sqrt(v2)
    nan = ~converged
    if nan.any():
        for arr in (p_sub, q_sub, loss, v, P, Q, l):
            arr[nan] = np.nan
    base = network.base_mva
    return SweepResult(network, p_sub * base, q_sub * base, loss * base, v, P, Q, l, converged, iterations)
