"""The paper's AC OPF (9) on the branch-flow model, in Pyomo, solved with Ipopt.

Formulation (per unit on baseMVA; flows P_k, Q_k run from the parent into the branch feeding bus
k + 1; loads and EV charging consume):

    minimise    p_sub = sum of the flows leaving the substation + its own load        (9a)
    subject to  (9b), i.e. (1)-(8):
                (1a) (1b) power balance with the aggregator powers P_agg
                (2)  l_k v_parent = P_k^2 + Q_k^2
                (3)  v_child = v_parent - 2 (r P + x Q) + (r^2 + x^2) l
                (4a) (4b) branch capacity with line charging, where the case rates a branch
                v_min^2 <= v <= v_max^2,  v_substation = V_slack^2

With every load fixed the problem has no freedom, and its optimum is the power flow that
grid.physics.sweep computes (they agree to 1e-6; tests/test_grid_agreement.py). The OPF is the reference
and the place to add controllable devices; the model is built once per network and re-solved
with new aggregator powers, which are mutable parameters.

Optional curtailment (`curtailment_penalty`): the aggregator powers become variables bounded by
what the EVs asked for (between 0 and the request), and each MW not delivered costs the penalty
in the objective, so the grid keeps its limits when EVs ask for more than it can carry. The
penalty (1e3 per MW by default) is far above the marginal loss, so power is curtailed only where a
limit binds. Curtailment is reported per bus.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

try:
    import pyomo.environ as pe
    from pyomo.common.errors import ApplicationError
    from pyomo.opt import SolverStatus, TerminationCondition
except ImportError as exc:  # the OPF is the `opf` extra; the sweep needs none of it
    raise ImportError("the AC OPF (--solver ipopt) needs Pyomo: pip install 'fedv2g[opf]' (and the ipopt "
                      "executable), or use --solver sweep, the exact power flow of the same equations") from exc

from grid.physics import sweep
from grid.physics.limits import Violation
from grid.physics.network import RadialNetwork


class OpfError(RuntimeError):
    """The OPF could not deliver an operating point; the message names the limit where it can."""

    def __init__(self, message: str, violations: list[Violation]):
        super().__init__(message)
        self.violations = violations


@dataclass
class OpfSolution:
    status: str  # "optimal", "infeasible" or "solver_error"
    p_sub_mw: float
    q_sub_mvar: float
    loss_mw: float
    v_pu: np.ndarray
    curtailment_mw: np.ndarray  # (n,) power not delivered per bus (zeros without curtailment)
    solve_ms: float
    message: str = ""
    violations: list[Violation] = field(default_factory=list)

    @property
    def v_min_pu(self) -> float:
        return float(np.min(self.v_pu))

    @property
    def v_max_pu(self) -> float:
        return float(np.max(self.v_pu))

    def require_optimal(self) -> OpfSolution:
        if self.status != "optimal":
            raise OpfError(self.message, self.violations)
        return self


def declare_variables(m: pe.ConcreteModel, net: RadialNetwork) -> None:
    """Branch flows P, Q, squared currents l >= 0, squared voltages v within their bounds."""
    m.BUS = pe.RangeSet(0, net.n_bus - 1)
    m.BRANCH = pe.RangeSet(0, net.n_bus - 2)
    m.P = pe.Var(m.BRANCH, initialize=0.0)
    m.Q = pe.Var(m.BRANCH, initialize=0.0)
    m.l = pe.Var(m.BRANCH, bounds=(0.0, None), initialize=0.0)
    vs2 = net.v_slack_pu**2
    m.v = pe.Var(
        m.BUS,
        bounds=lambda _, j: (net.v_min_pu[j] ** 2, net.v_max_pu[j] ** 2),
        initialize=vs2,
    )
    m.v[0].fix(vs2)  # the substation holds its voltage
    m.p_agg_request = pe.Param(m.BUS, mutable=True, initialize=0.0)  # what the EVs ask for, per unit


def declare_aggregator_power(m: pe.ConcreteModel, curtailment: bool) -> None:
    """P_agg per bus: the EVs' request (eq. (7)), or a variable between 0 and it when curtailing."""
    if curtailment:
        m.p_agg = pe.Var(m.BUS, initialize=0.0)
    else:
        m.p_agg = pe.Expression(m.BUS, rule=lambda m, j: m.p_agg_request[j])


def declare_active_power_balance(m: pe.ConcreteModel, net: RadialNetwork) -> None:
    """Eq. (1a): the flow into bus j's branch, less its losses, feeds j's load, its aggregator and its children."""
    children = _children(net)

    def rule(m: pe.ConcreteModel, k: int) -> object:
        j = k + 1
        return m.P[k] - net.r_pu[k] * m.l[k] == (
            net.pd_pu[j] + m.p_agg[j] + net.gsh_pu[j] * m.v[j] + sum(m.P[c - 1] for c in children[j])
        )

    m.active_power_balance = pe.Constraint(m.BRANCH, rule=rule)


def declare_reactive_power_balance(m: pe.ConcreteModel, net: RadialNetwork) -> None:
    """Eq. (1b): as (1a) for reactive power; shunts (bus Bs and half the line charging) supply Q."""
    children = _children(net)

    def rule(m: pe.ConcreteModel, k: int) -> object:
        j = k + 1
        return m.Q[k] - net.x_pu[k] * m.l[k] == (
            net.qd_pu[j] - net.bsh_pu[j] * m.v[j] + sum(m.Q[c - 1] for c in children[j])
        )

    m.reactive_power_balance = pe.Constraint(m.BRANCH, rule=rule)


def declare_squared_current(m: pe.ConcreteModel, net: RadialNetwork) -> None:
    """Eq. (2): l = (P^2 + Q^2) / v at the sending end, written without the division."""
    par = net.parent

    m.squared_current = pe.Constraint(
        m.BRANCH, rule=lambda m, k: m.l[k] * m.v[int(par[k + 1])] == m.P[k] ** 2 + m.Q[k] ** 2
    )


def declare_voltage_drop(m: pe.ConcreteModel, net: RadialNetwork) -> None:
    """Eq. (3): v_parent - v_child = 2 (r P + x Q) - (r^2 + x^2) l."""
    par, r, x = net.parent, net.r_pu, net.x_pu

    def rule(m: pe.ConcreteModel, k: int) -> object:
        return m.v[int(par[k + 1])] - m.v[k + 1] == 2 * (r[k] * m.P[k] + x[k] * m.Q[k]) - (
            r[k] ** 2 + x[k] ** 2
        ) * m.l[k]

    m.voltage_drop = pe.Constraint(m.BRANCH, rule=rule)


def declare_branch_capacity(m: pe.ConcreteModel, net: RadialNetwork) -> None:
    """Eqs. (4a)(4b): current at either end, line charging included, within the rating (rated branches only)."""
    rated = [k for k in range(net.n_bus - 1) if np.isfinite(net.l_max_pu[k])]
    par, b, x, lim = net.parent, net.b_pu, net.x_pu, net.l_max_pu
    m.RATED = pe.Set(initialize=rated)
    m.branch_capacity_sending = pe.Constraint(
        m.RATED,
        rule=lambda m, k: m.l[k] + 0.25 * m.v[int(par[k + 1])] * b[k] ** 2 - b[k] * m.Q[k] <= lim[k],
    )
    m.branch_capacity_receiving = pe.Constraint(
        m.RATED,
        rule=lambda m, k: m.l[k] + 0.25 * m.v[k + 1] * b[k] ** 2 + b[k] * (m.Q[k] - x[k] * m.l[k]) <= lim[k],
    )


def declare_objective(m: pe.ConcreteModel, net: RadialNetwork, curtailment_penalty: float | None) -> None:
    """Eq. (9a): minimise the substation's active power (the loss, the other loads being fixed)."""
    root = [k for k in range(net.n_bus - 1) if net.parent[k + 1] == 0]
    vs2 = net.v_slack_pu**2
    m.p_sub = pe.Expression(expr=sum(m.P[k] for k in root) + net.pd_pu[0] + m.p_agg[0] + net.gsh_pu[0] * vs2)
    m.q_sub = pe.Expression(expr=sum(m.Q[k] for k in root) + net.qd_pu[0] - net.bsh_pu[0] * vs2)
    if curtailment_penalty is None:
        m.objective = pe.Objective(expr=m.p_sub)
    else:
        # |request - p_agg| is linear: p_agg lies between 0 and the request, so the sign is known.
        m.curtail_sign = pe.Param(m.BUS, mutable=True, initialize=0.0)
        m.objective = pe.Objective(
            expr=m.p_sub
            + curtailment_penalty * sum(m.curtail_sign[j] * (m.p_agg_request[j] - m.p_agg[j]) for j in m.BUS)
        )


def _children(net: RadialNetwork) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in range(net.n_bus)]
    for j in range(1, net.n_bus):
        kids[int(net.parent[j])].append(j)
    return kids


class AcOpf:
    """Eq. (9a) (9b): the OPF model of one network, built once and re-solved for each set of aggregator
    powers; (9b)'s constraints (1)-(8) are the declare_* functions above, (6)-(8) enter through P_agg."""

    IPOPT_OPTIONS = {
        "tol": 1e-10,
        "acceptable_tol": 1e-9,
        "constr_viol_tol": 1e-10,
        "max_iter": 200,
        "print_level": 0,
    }

    def __init__(self, network: RadialNetwork, curtailment_penalty: float | None = None):
        if curtailment_penalty is not None and not (np.isfinite(curtailment_penalty) and curtailment_penalty > 0):
            raise ValueError(f"curtailment_penalty must be a positive number, got {curtailment_penalty}")
        self.network = network
        self.curtailment_penalty = curtailment_penalty
        m = pe.ConcreteModel(name=f"opf_{network.name}")
        declare_variables(m, network)
        declare_aggregator_power(m, curtailment_penalty is not None)
        declare_active_power_balance(m, network)
        declare_reactive_power_balance(m, network)
        declare_squared_current(m, network)
        declare_voltage_drop(m, network)
        declare_branch_capacity(m, network)
        declare_objective(m, network, curtailment_penalty)
        self.model = m
        self.solver = pe.SolverFactory("ipopt")
        if not self.solver.available(exception_flag=False):
            raise OpfError(
                "Ipopt is not available to Pyomo (no 'ipopt' executable on PATH): on Debian 12, bash "
                "deploy/setup.sh builds /usr/local/bin/ipopt; elsewhere install Ipopt (e.g. conda install -c "
                "conda-forge ipopt), or use --solver sweep, the exact power flow of the same equations", []
            )
        self.solver.options.update(self.IPOPT_OPTIONS)
        # Start every solve from the no-EV power flow: the same point for every request, so a
        # solve does not depend on what was solved before it (reproducible), and close to the answer.
        base = sweep.solve(network, np.zeros(network.n_bus))
        self._start = (base.p_branch_pu[0], base.q_branch_pu[0], base.l_pu[0], base.v_pu[0] ** 2)

    def _initialise(self) -> None:
        m, (P, Q, l, v2) = self.model, self._start
        for k in m.BRANCH:
            m.P[k].value, m.Q[k].value, m.l[k].value = float(P[k]), float(Q[k]), float(l[k])
        for j in m.BUS:
            if j:
                m.v[j].value = float(v2[j])

    def solve(self, p_agg_mw: np.ndarray) -> OpfSolution:
        """Solve for aggregator powers `p_agg_mw` (n,) in MW in the network's internal bus order."""
        net, m = self.network, self.model
        request = sweep.check_injections(net, p_agg_mw)[0] / net.base_mva
        for j in m.BUS:
            m.p_agg_request[j] = float(request[j])
        if self.curtailment_penalty is not None:
            for j in m.BUS:
                lo, hi = sorted((0.0, float(request[j])))
                m.p_agg[j].setlb(lo)
                m.p_agg[j].setub(hi)
                m.p_agg[j].value = hi if request[j] > 0 else lo
                m.curtail_sign[j] = float(np.sign(request[j]))
        self._initialise()
        t0 = time.perf_counter()
        try:
            result = self.solver.solve(m, load_solutions=False, tee=False)
            term = result.solver.termination_condition
            ok = result.solver.status == SolverStatus.ok and term == TerminationCondition.optimal
        except ApplicationError as exc:  # Ipopt crashed or refused its options
            term, ok = f"error: {exc}", False
        solve_ms = (time.perf_counter() - t0) * 1e3
        if ok:
            m.solutions.load_from(result)
            return self._solution(request, solve_ms)
        # Name the broken limit: the power flow of the same request tells which bound is violated.
        pf = sweep.solve(net, request * net.base_mva)
        violations = pf.violations(0)
        infeasible = "infeasible" in str(term).lower()
        status = "infeasible" if infeasible or violations else "solver_error"
        detail = "; ".join(str(v) for v in violations[:3]) or f"Ipopt stopped: {term}"
        more = f" (and {len(violations) - 3} more)" if len(violations) > 3 else ""
        nan = float("nan")
        return OpfSolution(
            status, nan, nan, nan, np.full(net.n_bus, nan), np.zeros(net.n_bus), solve_ms,
            message=f"{net.name}: no feasible operating point: {detail}{more}",
            violations=violations,
        )

    def _solution(self, request: np.ndarray, solve_ms: float) -> OpfSolution:
        net, m = self.network, self.model
        base = net.base_mva
        v = np.sqrt(np.array([pe.value(m.v[j]) for j in m.BUS]))
        loss = sum(net.r_pu[k] * pe.value(m.l[k]) for k in m.BRANCH)
        delivered = np.array([pe.value(m.p_agg[j]) for j in m.BUS])
        return OpfSolution(
            "optimal",
            float(pe.value(m.p_sub)) * base,
            float(pe.value(m.q_sub)) * base,
            float(loss) * base,
            v,
            (request - delivered) * base,
            solve_ms,
        )
