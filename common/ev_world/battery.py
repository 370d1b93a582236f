"""EV battery, power and reward equations of the paper, vectorised over EVs with numpy.

One function per equation; each docstring cites its number (see /shared/paper/EQUATIONS.md).
All arrays broadcast elementwise; the leading axis is the EV axis where there is one.
Times are integer slot indices (hours).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def validate_actions(a: ArrayLike, a_min: float, a_max: float, policy: str = "clip") -> FloatArray:
    """Check charging rates before they touch the physics.

    NaN or infinite rates always raise ValueError naming the EV index and value. Finite rates outside
    [a_min, a_max] are clipped to the bounds (policy 'clip', the default: what an RL policy with a
    squashed Gaussian never produces, but a hand-written controller may) or raise (policy 'error').
    """
    a = np.asarray(a, dtype=np.float64)
    bad = ~np.isfinite(a)
    if bad.any():
        i = int(np.flatnonzero(bad.ravel())[0])
        raise ValueError(f"action[{i}] = {float(a.ravel()[i])} is not finite (allowed range [{a_min}, {a_max}])")
    if policy == "error":
        out = (a < a_min) | (a > a_max)
        if out.any():
            i = int(np.flatnonzero(out.ravel())[0])
            raise ValueError(f"action[{i}] = {float(a.ravel()[i])} is outside the allowed range [{a_min}, {a_max}]")
        return a
    if policy != "clip":
        raise ValueError(f"out_of_range_action policy {policy!r} is not 'clip' or 'error'")
    return np.minimum(np.maximum(a, a_min), a_max)  # np.clip is slower on small arrays


def apply_min_rate(a: ArrayLike, min_rate: float) -> FloatArray:
    """A request below the pile's minimum rate is idle: |a| < min_rate -> a = 0 (docs/modeling-choices.md)."""
    a = np.asarray(a, dtype=np.float64)
    return np.where(np.abs(a) < min_rate, 0.0, a)


def cut_rate_to_soc_bounds(soc: ArrayLike, a: ArrayLike) -> FloatArray:
    """The part of a rate that would push SoC out of [0, 1] is cut off (neither paid for nor delivered).

    Eq. (5) has SoC_{t+1} = SoC_t + a_t with SoC in [0, 1]; the applied rate is clip(a, -SoC, 1 - SoC).
    """
    soc = np.asarray(soc, dtype=np.float64)
    return np.minimum(np.maximum(np.asarray(a, dtype=np.float64), -soc), 1.0 - soc)


def soc_transition(soc: ArrayLike, a: ArrayLike, plugged: ArrayLike) -> FloatArray:
    """Eq. (5): SoC_{t+1} = SoC_t + a_t while connected (t_a <= t < t_d), else SoC_t.

    `a` must already be cut to the SoC bounds (cut_rate_to_soc_bounds); the result is clipped to [0, 1]
    only to remove floating-point round-off.
    """
    soc = np.asarray(soc, dtype=np.float64)
    nxt = np.where(np.asarray(plugged, dtype=bool), soc + np.asarray(a, dtype=np.float64), soc)
    return np.minimum(np.maximum(nxt, 0.0), 1.0)


def ev_power_mw(a: ArrayLike, capacity_mwh: float, eta_c: float, eta_d: float) -> FloatArray:
    """Eq. (6): power drawn from the grid, + = charging (G2V), - = discharging (V2G), in MW.

    P = a*C/eta_c for a > 0 and P = eta_d*a*C for a <= 0. The paper prints the V2G branch as
    -eta_d*a*C under P = -P^V2G; with a < 0 that is P^V2G = eta_d*|a|*C delivered to the grid, so
    P = -eta_d*|a|*C = eta_d*a*C (energy per 1-h slot equals power).
    """
    a = np.asarray(a, dtype=np.float64)
    return np.where(a > 0.0, a * capacity_mwh / eta_c, eta_d * a * capacity_mwh)


def aggregator_power_mw(station_index: ArrayLike, p_mw: ArrayLike, n_stations: int) -> FloatArray:
    """Eq. (7): P_agg_s = sum of the powers of the EVs at station s (stations indexed 0..n-1).

    `p_mw` may carry leading scenario axes (..., N); the result is (..., n_stations).
    """
    idx = np.asarray(station_index, dtype=np.intp)
    p = np.asarray(p_mw, dtype=np.float64)
    onehot = np.zeros((idx.shape[0], n_stations))
    onehot[np.arange(idx.shape[0]), idx] = 1.0
    return p @ onehot


def power_limits_mw(a_min: float, a_max: float, capacity_mwh: float, eta_c: float,
                    eta_d: float) -> tuple[float, float]:
    """Eq. (8): (-P_bar^V2G, P_bar^G2V), the power limits implied by the rate limits through eq. (6)."""
    lo = float(ev_power_mw(np.float64(a_min), capacity_mwh, eta_c, eta_d))
    hi = float(ev_power_mw(np.float64(a_max), capacity_mwh, eta_c, eta_d))
    return lo, hi


def check_power_limits(p_mw: ArrayLike, lo_mw: float, hi_mw: float, tol: float = 1e-12) -> None:
    """Eq. (8): -P_bar^V2G <= P <= P_bar^G2V; raises ValueError naming the first EV that breaks it."""
    p = np.asarray(p_mw, dtype=np.float64)
    bad = (p < lo_mw - tol) | (p > hi_mw + tol)
    if bad.any():
        i = int(np.flatnonzero(bad.ravel())[0])
        raise ValueError(f"EV power[{i}] = {p.ravel()[i]} MW is outside eq. (8) limits [{lo_mw}, {hi_mw}] MW")


def expected_soc(t: ArrayLike, t_a: ArrayLike, t_d: ArrayLike, beta1: ArrayLike, beta2: ArrayLike) -> FloatArray:
    """Eq. (10): anxiety-expected SoC^x(t) = beta1 (exp(-beta2 (t-t_a)/(t_d-t_a)) - 1) / (exp(-beta2) - 1).

    Rises from 0 at t = t_a to beta1 at t = t_d; larger beta2 reaches it earlier. Defined where
    t_d > t_a (elsewhere the result is 0); the caller restricts it to [t_x, t_d).
    """
    t = np.asarray(t, dtype=np.float64)
    t_a = np.asarray(t_a, dtype=np.float64)
    span = np.asarray(t_d, dtype=np.float64) - t_a
    ok = span > 0
    frac = np.where(ok, (t - t_a) / np.where(ok, span, 1.0), 0.0)
    b2 = np.asarray(beta2, dtype=np.float64)
    return np.where(ok, np.asarray(beta1) * np.expm1(-b2 * frac) / np.expm1(-b2), 0.0)


def power_reward(price: ArrayLike, a: ArrayLike, plugged: ArrayLike) -> FloatArray:
    """Eq. (11): r^p = -xi_t * a_t for t_a <= t < t_d (0 while driving); xi is the normalised price."""
    return np.where(np.asarray(plugged, dtype=bool), -np.asarray(price) * np.asarray(a), 0.0)


def time_anxiety_reward(t: ArrayLike, t_x: ArrayLike, t_d: ArrayLike, soc_x: ArrayLike,
                        soc: ArrayLike) -> FloatArray:
    """Eq. (12): r^ta = -max(SoC^x_t - SoC_t, 0)^2 for t_x <= t < t_d, 0 before t_x (and outside)."""
    t = np.asarray(t)
    active = (t >= np.asarray(t_x)) & (t < np.asarray(t_d))
    gap = np.maximum(np.asarray(soc_x, dtype=np.float64) - np.asarray(soc, dtype=np.float64), 0.0)
    return np.where(active, -(gap**2), 0.0)


def range_anxiety_reward(t: ArrayLike, t_d: ArrayLike, soc_d: ArrayLike, soc: ArrayLike) -> FloatArray:
    """Eq. (13): r^ra = -max(SoC^d - SoC_t, 0)^2 at t = t_d (departure), 0 at every other t."""
    gap = np.maximum(np.asarray(soc_d, dtype=np.float64) - np.asarray(soc, dtype=np.float64), 0.0)
    return np.where(np.asarray(t) == np.asarray(t_d), -(gap**2), 0.0)


def anxiety_reward(r_ta: ArrayLike, r_ra: ArrayLike, kappa_ta: float, kappa_ra: float) -> FloatArray:
    """Eq. (14): r^a = kappa_ta * r^ta + kappa_ra * r^ra."""
    return kappa_ta * np.asarray(r_ta, dtype=np.float64) + kappa_ra * np.asarray(r_ra, dtype=np.float64)


def grid_reward(g_mw: ArrayLike, g_i_mw: ArrayLike, a: ArrayLike) -> FloatArray:
    """Eq. (16): r^g = -max(g_t - g_i,t, 0) if a > 0; min(g_t - g_i,t, 0) if a < 0; 0 if a = 0.

    g_t (eq. 15) is the substation power change with all EVs, g_i,t the change with EV i alone (MW).
    """
    a = np.asarray(a, dtype=np.float64)
    d = np.asarray(g_mw, dtype=np.float64) - np.asarray(g_i_mw, dtype=np.float64)
    return np.where(a > 0.0, -np.maximum(d, 0.0), np.where(a < 0.0, np.minimum(d, 0.0), 0.0))


def sum_reward(r_p: ArrayLike, r_a: ArrayLike, r_g: ArrayLike, lambda_p: float, lambda_a: float,
               lambda_g: float) -> FloatArray:
    """Eq. (17): r = lambda_p * r^p + lambda_a * r^a + lambda_g * r^g."""
    return (lambda_p * np.asarray(r_p, dtype=np.float64) + lambda_a * np.asarray(r_a, dtype=np.float64)
            + lambda_g * np.asarray(r_g, dtype=np.float64))
