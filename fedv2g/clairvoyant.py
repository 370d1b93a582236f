"""The clairvoyant reference of Table I: the fleet schedule a planner that knows each test day in advance
would choose, and an upper bound on what any schedule can earn.

For one test day the planner is given every price, every parking session, every anxiety window and the
initial SoC (``FleetEnv.day_problem``) and looks for the 30 EVs' rates a_{i,t} that maximise the fleet's
sum reward (17). Eq. (16) makes that a mixed-integer problem: an EV's grid reward depends on the sign of
its own rate (a fixed charge when it charges, whatever the amount) and, linearly, on the others' powers.

* **Upper bound** (a relaxation): the grid reward (16) is never positive, so the fleet can earn at most
  the sum over EVs of each EV's best power (11) and anxiety (12)-(14) reward alone. That is one linear
  program per EV: SoC dynamics (5) with the cut at [0, 1], and eqs. (12)-(13) as the maximum of their
  tangent lines (a convex cost under-estimated by tangents, so the LP optimum is >= the quadratic one).
  Trips drain ``driving_consumption_per_h`` per hour without the environment's floor at 0 (a schedule
  that empties the battery on the road is left out of the bound; none of the schedules here does that).
* **Feasible schedule** (a lower bound on the best): coordinate ascent on the fleet's sum reward, one EV
  at a time, each step a mixed-integer program solved by HiGHS (``scipy.optimize.milp``): binaries for
  "charging" and "discharging" in each slot, the EV's own grid penalty from the others' powers, and the
  change its power makes to the others' grid rewards (concave, as hypographs). g_t - g_i,t is taken as
  the others' summed power (lossless) inside the program; the schedule is then *scored exactly* by the
  environment (AC power flow of eq. (15), eqs. (5)-(17)), and that score is the reference.

The reference is evaluated by ``client.evaluation.evaluate`` like any policy (``ClairvoyantPolicy``
plans each day at its first slot), so its days, seeds and components are those of every other row.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import sparse
from scipy.optimize import Bounds, LinearConstraint, milp

from client.envs.fleet_env import DayProblem, FleetEnv
from common.ev_world import battery as em
from common.ev_world.config import EVWorldConfig

# Tangent points of gap^2 on [0, 1]: spacing h under-estimates gap^2 by at most h^2 / 4 (6e-5 here).
TANGENTS = np.linspace(0.0, 1.0, 65)


@dataclass
class _Rows:
    """Sparse constraint rows lb <= A x <= ub, collected row by row."""

    rows: list[int] = field(default_factory=list)
    cols: list[int] = field(default_factory=list)
    vals: list[float] = field(default_factory=list)
    lb: list[float] = field(default_factory=list)
    ub: list[float] = field(default_factory=list)

    def add(self, entries: list[tuple[int, float]], lb: float, ub: float) -> None:
        r = len(self.lb)
        for c, v in entries:
            self.rows.append(r)
            self.cols.append(c)
            self.vals.append(v)
        self.lb.append(lb)
        self.ub.append(ub)

    def constraint(self, n_vars: int) -> LinearConstraint:
        a = sparse.csr_array((self.vals, (self.rows, self.cols)), shape=(len(self.lb), n_vars))
        return LinearConstraint(a, np.array(self.lb), np.array(self.ub))


@dataclass(frozen=True)
class EVPlan:
    rate: NDArray[np.float64]  # (L,) a_t = c_t - d_t
    objective: float  # the program's value (reward, maximised)


def plan_ev(problem: DayProblem, i: int, world: EVWorldConfig, others_mw: NDArray[np.float64] | None = None,
            others_sign: NDArray[np.float64] | None = None, selfish: bool = False) -> EVPlan:
    """EV i's best schedule, alone (``others_mw`` None: the grid-free LP of the upper bound) or against the
    other EVs' fixed powers ``others_mw`` (L, n) and signs (L, n) (column i ignored): the MILP step, which
    counts what EV i's power does to the others' grid rewards too, unless ``selfish`` (EV i's own reward
    only: its best response)."""
    b, w = world.battery, world.reward
    h, use = b.slot_hours, b.driving_consumption_per_h * b.slot_hours
    pc, pd = b.capacity_mwh / b.eta_c, b.capacity_mwh * b.eta_d  # MW per unit of charge / discharge rate
    plug = problem.plugged[:, i]
    L = plug.size
    grid = others_mw is not None
    # Variable blocks: c, d (L each), s (L + 1), e_ta, e_ra (L each); with the grid: zc, zd (L each) and
    # one hypograph variable per (slot, other active EV).
    C, D, S, ETA, ERA = 0, L, 2 * L, 3 * L + 1, 4 * L + 1
    n_vars = 5 * L + 1
    cost = np.zeros(n_vars)
    lo, hi = np.zeros(n_vars), np.full(n_vars, np.inf)
    hi[C:C + L] = np.where(plug, b.a_max, 0.0)
    hi[D:D + L] = np.where(plug, -b.a_min, 0.0)
    lo[S:S + L + 1], hi[S:S + L + 1] = 0.0, 1.0
    lo[S], hi[S] = problem.soc0[i], problem.soc0[i]
    rows = _Rows()
    for t in range(L):
        # Eq. (5): s_{t+1} = s_t + h (c_t - d_t) while parked; trips drain `use` per slot.
        drain = 0.0 if plug[t] else -use
        rows.add([(S + t + 1, 1.0), (S + t, -1.0), (C + t, -h), (D + t, h)], drain, drain)
        # Eq. (11): r^p = -xi_t a_t, maximised (cost = -reward).
        cost[C + t] += w.lambda_p * problem.price_norm[t, i]
        cost[D + t] -= w.lambda_p * problem.price_norm[t, i]
        # Eqs. (12)-(14): e >= max over tangents of gap^2 at g0: 2 g0 (target - s_t) - g0^2.
        for on, target, col, kappa in ((problem.time_anxiety, problem.soc_x, ETA, w.kappa_ta),
                                       (problem.range_anxiety, problem.soc_d, ERA, w.kappa_ra)):
            if on[t, i]:
                cost[col + t] = w.lambda_a * kappa
                for g0 in TANGENTS[1:]:
                    rows.add([(col + t, 1.0), (S + t, 2.0 * g0)], 2.0 * g0 * target[t, i] - g0**2, np.inf)
            else:
                hi[col + t] = 0.0
    integrality = np.zeros(n_vars)
    if grid:
        assert others_sign is not None
        others = np.delete(np.arange(others_mw.shape[1]), i)
        total = others_mw[:, others].sum(axis=1)  # lossless g_t - g_i,t, the others' power
        ZC, ZD = n_vars, n_vars + L
        extra: list[tuple[float, float, float]] = []  # (lo, hi, cost) of the new variables
        extra += [(0.0, 1.0 if plug[t] else 0.0, w.lambda_g * max(total[t], 0.0)) for t in range(L)]
        extra += [(0.0, 1.0 if plug[t] else 0.0, w.lambda_g * max(-total[t], 0.0)) for t in range(L)]
        for t in range(L):
            rows.add([(C + t, 1.0), (ZC + t, -b.a_max)], -np.inf, 0.0)
            rows.add([(D + t, 1.0), (ZD + t, b.a_min)], -np.inf, 0.0)
            rows.add([(C + t, 1.0), (ZC + t, -b.min_rate)], 0.0, np.inf)
            rows.add([(D + t, 1.0), (ZD + t, -b.min_rate)], 0.0, np.inf)
            rows.add([(ZC + t, 1.0), (ZD + t, 1.0)], -np.inf, 1.0)
        col = n_vars + 2 * L
        for t in range(L):
            if not plug[t] or selfish:
                continue
            for j in others:
                sign = others_sign[t, j]
                if sign == 0:
                    continue
                k_j = total[t] - others_mw[t, j]  # the power of every EV but i and j
                # j charging: r^g_j = -max(k_j + P_i, 0) >= w  <=>  w <= 0, w + P_i <= -k_j.
                # j discharging: r^g_j = min(k_j + P_i, 0) >= w  <=>  w <= 0, w - P_i <= k_j.
                s = 1.0 if sign > 0 else -1.0
                rows.add([(col, 1.0), (C + t, s * pc), (D + t, -s * pd)], -np.inf, -s * k_j)
                extra.append((-np.inf, 0.0, -w.lambda_g))
                col += 1
        n_new = len(extra)
        cost = np.concatenate([cost, [e[2] for e in extra]])
        lo = np.concatenate([lo, [e[0] for e in extra]])
        hi = np.concatenate([hi, [e[1] for e in extra]])
        integrality = np.concatenate([integrality, np.ones(2 * L), np.zeros(n_new - 2 * L)])
        n_vars += n_new
    res = milp(cost, constraints=rows.constraint(n_vars), bounds=Bounds(lo, hi), integrality=integrality,
               options={"mip_rel_gap": 1e-6, "time_limit": 60.0})
    if res.x is None:
        raise RuntimeError(f"clairvoyant plan of EV {i}: {res.message}")
    rate = res.x[C:C + L] - res.x[D:D + L]
    rate = np.where(np.abs(rate) < 1e-9, 0.0, rate)
    return EVPlan(rate=rate, objective=-float(res.fun))


def _power_mw(rate: NDArray[np.float64], world: EVWorldConfig) -> NDArray[np.float64]:
    """Eq. (6) for the world's battery."""
    b = world.battery
    return em.ev_power_mw(rate, b.capacity_mwh, b.eta_c, b.eta_d)


@dataclass(frozen=True)
class DayPlan:
    rates: NDArray[np.float64]  # (L, n)
    upper_bound: float  # sum over EVs of the grid-free optimum (reward, >= any schedule's)


def plan_day(problem: DayProblem, world: EVWorldConfig, sweeps: int = 3) -> DayPlan:
    """The fleet's schedule for one day: every EV's grid-free optimum, then ``sweeps`` rounds of
    coordinate ascent with the grid reward (one MILP per EV and round, the others held fixed)."""
    n = problem.plugged.shape[1]
    alone = [plan_ev(problem, i, world) for i in range(n)]
    rates = np.stack([p.rate for p in alone], axis=1)
    for _ in range(sweeps):
        before = rates.copy()
        for i in range(n):
            power = _power_mw(rates, world)
            rates[:, i] = plan_ev(problem, i, world, power, np.sign(rates)).rate
        if np.allclose(before, rates, atol=1e-7):
            break
    return DayPlan(rates=rates, upper_bound=float(sum(p.objective for p in alone)))


class ClairvoyantPolicy:
    """Acts on ``env`` by the day's plan, made at each episode's first slot from ``env.day_problem()``.

    One day at a time: in a continuous test (test_protocol 'continuous') each day's plan starts from the
    SoC and overnight session the previous day's plan left, and values nothing after the day's end, so
    the schedule stays feasible (a lower bound on the best) under either protocol.
    ``upper_bounds`` collects each day's fleet-wide grid-free optimum (a reward summed over EVs)."""

    def __init__(self, env: FleetEnv, sweeps: int = 3) -> None:
        self.env, self.sweeps = env, sweeps
        self.plan: DayPlan | None = None
        self.upper_bounds: list[float] = []

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        if self.env.slot == 0:
            self.plan = plan_day(self.env.day_problem(), self.env.config, self.sweeps)
            self.upper_bounds.append(self.plan.upper_bound)
        assert self.plan is not None
        return self.plan.rates[self.env.slot].astype(np.float32)[:, None]


def unilateral_gains(env: FleetEnv, policy: Any, days: int, seed: int = 10_000) -> dict[str, Any]:
    """How far a fleet policy is from an equilibrium of eq. (17), on the first ``days`` test days.

    The policy acts deterministically; then each EV in turn replaces its own day by its best response
    (``plan_ev(selfish=True)``) to the others' recorded powers, and the environment scores the fleet
    again. The others' actions stay as recorded: their states do not depend on another EV's rate (g_t
    is not in the state). Returns per EV and day means of the deviating EV's own gain, of what the
    deviation costs the others together, and the policy's own sum, all in eq. (17)'s units."""
    from client.evaluation import requested, test_days
    from common.ev_world.scenarios import OneDay

    own, others, base = [], [], []
    for k, day in enumerate(test_days(env, days)):
        options = {"scenario": OneDay("test", date=day)}
        obs = env.reset(seed=seed + k, options=options)
        problem = env.day_problem()
        rates, rewards = [], []
        for _ in range(env.n_slots):
            a = np.asarray(requested(policy, obs), dtype=np.float64).reshape(-1)
            obs, r, _, _, info = env.step(a)
            rates.append(info["a_applied"])
            rewards.append(r)
        rates_arr, total = np.array(rates), np.sum(rewards, axis=0)
        base.append(float(total.mean()))
        power = _power_mw(rates_arr, env.config)
        for i in range(env.n):
            deviated = rates_arr.copy()
            deviated[:, i] = plan_ev(problem, i, env.config, power, np.sign(rates_arr), selfish=True).rate
            env.reset(seed=seed + k, options=options)
            again = np.zeros(env.n)
            for t in range(env.n_slots):
                again += env.step(deviated[t])[1]
            gain = again - total
            own.append(float(gain[i]))
            others.append(float(np.delete(gain, i).sum()))
    return {"days": days, "policy_sum_per_day": float(np.mean(base)),
            "own_gain_per_day": float(np.mean(own)), "own_gain_max": float(np.max(own)),
            "others_change_per_day": float(np.mean(others))}


def place(value: float, random: float, reference: float) -> float:
    """Where a test sum lies between the random fleet (0) and the clairvoyant reference (1)."""
    return (value - random) / (reference - random)


def reference_report(env: FleetEnv, days: int, seed: int = 10_000, sweeps: int = 3) -> dict[str, Any]:
    """The clairvoyant schedule scored exactly on the test days, and the upper bound per EV beside it."""
    from client.evaluation import evaluate

    policy = ClairvoyantPolicy(env, sweeps)
    report = evaluate(env, policy, days=days, seed=seed).as_dict()
    report["upper_bound_sum"] = float(np.sum(policy.upper_bounds) / env.n)
    report["sweeps"] = sweeps
    return report
