"""Table I (b) of the paper against what its own fleet can produce (docs/paper-claims.md, claim 2).

The paper gives sigma_g = 0.5163 MW for SAC without the grid reward (the text: "the standard deviations of
the SAC-MARL and SAC are 0.0919 and 0.5163"; Table I (b): 51.63 in units of 1e-2 MW). sigma_g is the standard
deviation of the power change g_t over the hourly slots of the test. Here it is bounded from the battery and
rate limits of the stated model (30 EVs, C = 0.03 MWh, a in [-0.2, 1] SoC/h, eta_c = eta_d = 0.98).

The bound, step by step (population std over any set of whole days of 24 hourly slots; with the sample std
the bound grows by sqrt(n / (n - 1)), 1.0002 for the 2,400 test slots):

1. Range. Eq. (6) maps a rate a to the power P(a) = a C / eta_c (a > 0) or eta_d a C (a <= 0), so each EV's
   power lies in [p_lo, p_hi] = [P(a_min), P(a_max)] (eq. (8), `power_limits_mw`), and the fleet's lossless
   g_t = sum_i P_i,t lies in [lo, hi] = [N p_lo, N p_hi] = [-0.1764, +0.9184] MW.
2. Loose bound. A variable confined to [lo, hi] has std <= (hi - lo) / 2 = 0.5474 MW. That alone does not
   exclude 0.5163.
3. Bhatia-Davis. For X in [lo, hi] with mean mu, E[(hi - X)(X - lo)] >= 0 gives
   E[X^2] <= (hi + lo) mu - hi lo, so Var X <= (hi - mu)(mu - lo): the variance of a two-valued variable
   that takes hi with probability p = (mu - lo) / (hi - lo) and lo otherwise, (hi - lo)^2 p (1 - p).
   For mu below the midpoint (hi + lo) / 2 the bound grows with mu, so an upper bound on mu bounds sigma_g.
4. Energy balance bounds mu. In one day an EV charges c and discharges d (SoC units, sums of a^+ and a^-
   over its plugged slots) and drives h hours, consuming at most u h (u = 0.05 SoC/h). SoC starts >= 0 and
   ends <= 1, so c - d <= E(h) = 1 + u h. Its slots: c <= a_max n_c, d <= |a_min| n_d, n_c + n_d <= 24 - h,
   so c / a_max + d / |a_min| <= 24 - h. Its energy from the grid is e_c c - e_d d with e_c = p_hi / a_max
   (MWh per unit SoC charged) and e_d = p_lo / a_min (MWh returned per unit SoC discharged); e_c > e_d, so
   the linear program's optimum has c - d = E and the slot constraint tight:
       d* = |a_min| (a_max (24 - h) - E) / (a_max + |a_min|),    energy(h) = e_c (E + d*) - e_d d*
   (when E > a_max (24 - h): c = a_max (24 - h), d = 0). Cycling (charging what is later discharged) raises
   the grid energy only by the round-trip loss e_c - e_d. So mu <= N max_h energy(h) / 24, day by day and
   over any set of days, whatever the start SoC (0 is the worst case: a fresh draw each day is covered).
5. Network losses (case74ds, the grid's sweep power flow): g_t = S_t + dL_t with S_t = sum_i P_i,t. With
   every marginal loss factor positive and growing with load, dL_t <= lam S_t^+ and dL_t >= -lam0 S_t^-,
   where lam is the largest marginal loss factor at the heaviest reachable state and lam0 the largest at no
   EV load. Then g_t <= (1 + lam) S_t^+ - S_t^-, g_t in [(1 + lam0) N p_lo, (1 + lam) N p_hi], and step 4
   holds with e_c scaled by (1 + lam). The test checks both inequalities on sampled states.
"""

from __future__ import annotations

import math

import numpy as np

from common.ev_world.battery import cut_rate_to_soc_bounds, ev_power_mw, power_limits_mw, soc_transition
from common.ev_world.config import EVWorldConfig

N_EVS = 30
SLOTS_PER_DAY = 24
PAPER_SIGMA_G_SAC = 0.5163  # MW, SAC without the grid reward (§IV.D text, Table I (b))
PAPER_SIGMA_G = {"fedsac": 0.0863, "sac-marl": 0.0919, "td3-marl": 0.1229, "ddpg-marl": 0.1241}  # MW
PAPER_DECLINE_PCT = {"fedsac": 83.28, "sac-marl": 82.2, "td3-marl": 76.2, "ddpg-marl": 75.96}
# Table I (a): sum, power, anxiety, grid per EV over the 100 test days.
PAPER_TABLE_A = {"ddpg-marl": (-5855, -211, -4136, -1508), "td3-marl": (-4763, 396, -3698, -1461),
                 "sac-marl": (-4412, 519, -3790, -1141), "fedsac": (-3720, 550, -3227, -1043)}


def _battery() -> tuple[float, float, float, float, float, float]:
    """(a_min, a_max, p_lo, p_hi, e_c, e_d) of the project's battery, through eqs. (6) and (8)."""
    b = EVWorldConfig().battery
    assert b.slot_hours == 1.0, "the bound counts 24 hourly slots a day with rates in SoC per slot"
    p_lo, p_hi = power_limits_mw(b.a_min, b.a_max, b.capacity_mwh, b.eta_c, b.eta_d)
    e_c = float(ev_power_mw(b.a_max, b.capacity_mwh, b.eta_c, b.eta_d)) / b.a_max
    e_d = float(ev_power_mw(b.a_min, b.capacity_mwh, b.eta_c, b.eta_d)) / b.a_min
    return b.a_min, b.a_max, p_lo, p_hi, e_c, e_d


def _consumption() -> float:
    return EVWorldConfig().battery.driving_consumption_per_h


def daily_energy_max(h: int, loss_charge: float = 0.0) -> float:
    """Step 4: the most energy (MWh) one EV can draw from the grid in a day with h hours of driving."""
    a_min, a_max, _, _, e_c, e_d = _battery()
    e_c *= 1.0 + loss_charge
    plugged = SLOTS_PER_DAY - h
    net = min(1.0 + _consumption() * h, a_max * plugged)  # c - d: SoC 0 -> 1 plus what was driven
    d = -a_min * (a_max * plugged - net) / (a_max - a_min)  # the most cycling the slots leave room for
    return e_c * (net + d) - e_d * d


def sigma_g_range(num_evs: int = N_EVS, loss_charge: float = 0.0, loss_discharge: float = 0.0) -> tuple[float, float]:
    _, _, p_lo, p_hi, _, _ = _battery()
    return num_evs * p_lo * (1.0 + loss_discharge), num_evs * p_hi * (1.0 + loss_charge)


def sigma_g_loose_bound(num_evs: int = N_EVS, loss_charge: float = 0.0, loss_discharge: float = 0.0) -> float:
    """Step 2: (hi - lo) / 2."""
    lo, hi = sigma_g_range(num_evs, loss_charge, loss_discharge)
    return (hi - lo) / 2.0


def sigma_g_bound(num_evs: int = N_EVS, max_driving_h: int = SLOTS_PER_DAY, loss_charge: float = 0.0,
                  loss_discharge: float = 0.0) -> float:
    """Steps 3-5: sqrt((hi - mu)(mu - lo)) with mu the energy balance's largest mean power."""
    lo, hi = sigma_g_range(num_evs, loss_charge, loss_discharge)
    energy = max(daily_energy_max(h, loss_charge) for h in range(max_driving_h + 1))
    mu = min(num_evs * energy / SLOTS_PER_DAY, (hi + lo) / 2.0)
    return math.sqrt((hi - mu) * (mu - lo))


def test_table_i_is_internally_consistent() -> None:
    # Each decline of Table I (b) is 1 - sigma_g / 0.5163, and each row of (a) adds up.
    for algo, sigma in PAPER_SIGMA_G.items():
        assert abs(100.0 * (1.0 - sigma / PAPER_SIGMA_G_SAC) - PAPER_DECLINE_PCT[algo]) < 0.01, algo
    for algo, (total, power, anxiety, grid) in PAPER_TABLE_A.items():
        assert power + anxiety + grid == total, algo


def test_range_and_loose_bound_by_hand() -> None:
    lo, hi = sigma_g_range()
    assert abs(hi - 30 * 0.03 / 0.98) < 1e-12  # 45/49 = 0.918367... MW: 30 EVs at a = 1
    assert abs(lo - (-30 * 0.98 * 0.2 * 0.03)) < 1e-12  # -0.1764 MW: 30 EVs at a = -0.2
    # (45/49 + 0.1764) / 2
    assert abs(sigma_g_loose_bound() - 0.5473836734693878) < 1e-9
    assert sigma_g_loose_bound() > PAPER_SIGMA_G_SAC  # the range alone does not rule 0.5163 out


def test_energy_balance_bound_excludes_the_papers_sac() -> None:
    loose = sigma_g_loose_bound()
    always_plugged = sigma_g_bound(max_driving_h=0)
    world_driving = sigma_g_bound(max_driving_h=11)  # at most 3 + 4 + 4 h of trips touch one day here
    any_driving = sigma_g_bound()
    # h = 0: mu = 30 x 0.0352591 / 24 = 0.0440740 MW, p = (mu - lo) / (hi - lo) = 29/144 exactly.
    lo, hi = sigma_g_range()
    p = 29.0 / 144.0
    assert abs(always_plugged - (hi - lo) * math.sqrt(p * (1.0 - p))) < 1e-12
    assert abs(always_plugged - 0.43904320747476233) < 1e-9
    assert abs(world_driving - 0.45197714622746876) < 1e-9
    assert abs(any_driving - 0.4628062991653761) < 1e-9  # the worst h is 21 h of driving
    assert always_plugged < world_driving < any_driving < loose
    assert any_driving < PAPER_SIGMA_G_SAC
    for algo, sigma in PAPER_SIGMA_G.items():
        assert sigma < always_plugged, algo
        # Paired with its own sigma_g, no algorithm can show its printed decline: the largest decline is
        # reached with sac at its bound.
        assert 100.0 * (1.0 - sigma / any_driving) < PAPER_DECLINE_PCT[algo], algo


def _simulate_sigma(rates: np.ndarray, plugged: np.ndarray, soc0: np.ndarray) -> float:
    """Lossless sigma_g of a fleet schedule (days, 24, n) run through eqs. (5)-(6); trips drain
    driving_consumption_per_h per hour, floored at 0 as the environment does."""
    b = EVWorldConfig().battery
    use = _consumption()
    g = np.zeros(rates.shape[:2])
    soc = soc0.copy()
    for t in range(SLOTS_PER_DAY):
        a = np.where(plugged[:, t], cut_rate_to_soc_bounds(soc, rates[:, t]), 0.0)
        g[:, t] = ev_power_mw(a, b.capacity_mwh, b.eta_c, b.eta_d).sum(axis=-1)
        soc = soc_transition(soc, a, plugged[:, t])
        soc = np.where(plugged[:, t], soc, np.maximum(soc - use, 0.0))
    return float(g.std())


def test_simulated_schedules_stay_below_the_bound() -> None:
    a_min, a_max, *_ = _battery()
    # Near-extremal: all 30 EVs in step, plugged all day, empty at 00:00 every day; charge, five
    # discharges, three times, then charge, four discharges, charge (c = 4.8, d = 3.8, ends full).
    day = [a_max, *[a_min] * 5] * 3 + [a_max, *[a_min] * 4, a_max]
    rates = np.tile(np.asarray(day)[None, :, None], (5, 1, N_EVS))
    plugged = np.ones_like(rates, dtype=bool)
    sigma = _simulate_sigma(rates, plugged, np.zeros((5, N_EVS)))
    bound = sigma_g_bound(max_driving_h=0)
    assert 0.97 * bound < sigma <= bound
    # Bang-bang schedules, every EV in step, random trips: never above the bound for any driving.
    rng = np.random.default_rng(0)
    days = 400
    one = np.where(rng.random((days, SLOTS_PER_DAY)) < rng.uniform(0.1, 0.5, (days, 1)), a_max, a_min)
    rates = np.repeat(one[:, :, None], N_EVS, axis=2)
    start = rng.integers(0, 12, days)
    length = rng.integers(0, 12, days)
    t = np.arange(SLOTS_PER_DAY)[None, :]
    driving = (t >= start[:, None]) & (t < (start + length)[:, None])
    plugged = np.repeat(~driving[:, :, None], N_EVS, axis=2)
    sigma = _simulate_sigma(rates, plugged, np.zeros((days, N_EVS)))
    assert sigma <= sigma_g_bound()


def test_bound_with_the_networks_losses() -> None:
    from client.envs.grid_link import InProcessGridLink
    from common.ev_world.drivers import assign_buses

    cfg = EVWorldConfig()
    b = cfg.battery
    link = InProcessGridLink(cfg.fleet.case)
    pc, stations = link._pc, link.station_bus_ids
    home, office = assign_buses(stations, cfg.fleet)
    home_bus, office_bus = stations[home], stations[office]
    p_lo, p_hi = power_limits_mw(b.a_min, b.a_max, b.capacity_mwh, b.eta_c, b.eta_d)
    eps = 1e-4

    def loss_factors(buses: np.ndarray, power: np.ndarray) -> np.ndarray:
        """d(g - S)/dP_i for each EV i, by forward differences."""
        n = len(buses)
        p = np.tile(power, (n + 1, 1))
        p[np.arange(1, n + 1), np.arange(n)] += eps
        g = pc.evaluate(buses, p).g_mw
        return (g[1:] - g[0]) / eps - 1.0

    at_home, at_office = loss_factors(home_bus, np.zeros(N_EVS)), loss_factors(office_bus, np.zeros(N_EVS))
    lam0 = float(max(at_home.max(), at_office.max()))
    worst = np.where(at_office > at_home, office_bus, home_bus)  # each EV at its station of larger losses
    lam = float(loss_factors(worst, np.full(N_EVS, p_hi)).max())
    assert 0.0 < lam0 < lam < 0.12
    # The two inequalities of step 5 on sampled states: each EV at home or office, extremes and mixtures.
    rng = np.random.default_rng(1)
    m = 120
    buses = np.where(rng.integers(0, 2, (m, N_EVS)) == 1, office_bus, home_bus)
    a = rng.uniform(b.a_min, b.a_max, (m, N_EVS))
    a[:40] = np.where(rng.random((40, N_EVS)) < rng.random((40, 1)), b.a_max, b.a_min)
    a[40:60] = np.where(rng.random((20, N_EVS)) < 0.3, 0.0, a[40:60])
    power = ev_power_mw(a, b.capacity_mwh, b.eta_c, b.eta_d)
    g = pc.evaluate(buses, power).g_mw
    s_plus, s_minus = np.clip(power, 0.0, None).sum(axis=1), np.clip(-power, 0.0, None).sum(axis=1)
    d_loss = g - (s_plus - s_minus)
    assert np.all(d_loss <= lam * s_plus + 1e-9)
    assert np.all(d_loss >= -lam0 * s_minus - 1e-9)
    lo, hi = sigma_g_range(loss_charge=lam, loss_discharge=lam0)
    corners = pc.evaluate(worst, np.stack([np.full(N_EVS, p_hi), np.full(N_EVS, p_lo)])).g_mw
    assert corners[0] <= hi and corners[1] >= lo
    with_losses = sigma_g_bound(loss_charge=lam, loss_discharge=lam0)
    assert sigma_g_bound() < with_losses < sigma_g_loose_bound(loss_charge=lam, loss_discharge=lam0)
    assert with_losses < PAPER_SIGMA_G_SAC
    assert sigma_g_bound(max_driving_h=11, loss_charge=lam, loss_discharge=lam0) < 0.50
