"""Evaluation on the held-out weekdays (§IV.E, Table I): rewards per component, sigma_g, voltages.

A policy here is anything with `act(obs (N, 53), deterministic) -> actions (N, 1)`: a trained
agent (its deterministic, squashed-mean action unless `evaluate(..., deterministic=False)` asks for its
sampled one), or one of the reference policies below: random, always-charge, a rule-based charger of
the kind the field's simulators ship, ACN-Sim's least-laxity-first charger, and a randomised spread of
that charger over each EV's slack (`reference_reports` evaluates them by name, REFERENCES).
"""

from __future__ import annotations

import datetime as dt
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol, Self

import gymnasium as gym
import numpy as np

from client.envs.fleet_env import FleetEnv
from common.ev_world.deadline import read_need
from common.ev_world.scenarios import OneDay


class Policy(Protocol):
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray: ...


def requested(policy: Policy, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
    """The policy's action (its deterministic one unless `deterministic` is False) as the EV requests it:
    an agent's idle band and deadline guard applied (BatchedAgent.request); any other policy's action as it is."""
    a = policy.act(obs, deterministic=deterministic)
    request = getattr(policy, "request", None)
    return request(a, obs) if request is not None else a


@dataclass
class ConstantPolicy:
    """Every EV asks for the same rate every slot (1.0: always charge at the maximum)."""

    rate: float

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        return np.full((len(obs), 1), self.rate, dtype=np.float32)


@dataclass
class RandomPolicy:
    """Uniform random rates in [low, high], seeded."""

    low: float
    high: float
    seed: int = 0
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    @classmethod
    def over(cls, action_space: gym.spaces.Box, seed: int = 0) -> RandomPolicy:
        """Uniform over an environment's action space."""
        return cls(float(action_space.low.min()), float(action_space.high.max()), seed)

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        return self.rng.uniform(self.low, self.high, (len(obs), 1)).astype(np.float32)


@dataclass
class RuleBasedPolicy:
    """A rule-based charger, each EV on its own observation: the reference the field's simulators ship
    beside learned controllers (CityLearn's RBC, a time-of-use rule; ACN-Sim's EDF / LLF deadline
    schedulers, whose least-laxity test is the `need` below).

    Per slot, with H past prices (`history_hours`; None: the observation's width less the 5 EV values),
    xi_t = obs[:, H - 1] the slot's own price, the
    window the last `window_hours` (24) prices xi_{t-23..t}, and the need (read_need): the least SoC the EV
    may hold at the end of this slot and still reach its SoC^d by its anxiety onset t_x charging at a_max,

        need_t = SoC^d - a_max * max(hours until t_x - slot_hours, 0),   hours until t_x = 24 * obs[:, H + 1]

    (so need_t = SoC^d in the slot before t_x and from t_x on), an EV
      * charges at a_max when SoC_t < need_t (waiting would leave it behind) or xi_t < the window's median;
      * else discharges at a_min (V2G) when xi_t > the window's 75th percentile (numpy's default
        method) and SoC_t + a_min * slot_hours > need_t (it stays above its need after the discharge);
      * else waits (a = 0).
    The slot counted off matters: SoC_{t_x}, which eq. (12) first judges, is the SoC after slot t_x - 1, so
    a need of SoC^d - a_max * (hours until t_x) would start charging one slot too late (on the table-i
    world's 100 test days that costs ten times a random policy's anxiety; this rule costs none).
    A driving EV's action is ignored by the environment, so it needs no case of its own. Deterministic:
    `deterministic` is accepted for the Policy interface and changes nothing.
    """

    a_min: float
    a_max: float
    window_hours: int = 24
    slot_hours: float = 1.0
    history_hours: int | None = None  # the state's price history; set it where the state has more (observe_grid)

    def __post_init__(self) -> None:
        if not self.a_min < 0.0 < self.a_max:
            raise ValueError(f"RuleBasedPolicy needs a_min < 0 < a_max, got [{self.a_min}, {self.a_max}]")
        if self.window_hours < 1:
            raise ValueError(f"window_hours must be at least 1, got {self.window_hours}")

    @classmethod
    def over(cls, action_space: gym.spaces.Box, window_hours: int = 24, slot_hours: float = 1.0,
             history_hours: int | None = None) -> RuleBasedPolicy:
        """The rule with an environment's action bounds (and its state's price history)."""
        return cls(float(action_space.low.min()), float(action_space.high.max()), window_hours, slot_hours,
                   history_hours)

    @classmethod
    def for_env(cls, env: FleetEnv) -> RuleBasedPolicy:
        """The rule for an environment: its action bounds, slot length and state layout."""
        return cls.over(env.action_space, **_layout(env))

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        seen = read_need(obs, self.a_max, self.slot_hours, self.history_hours)
        at, soc, need = seen.at, seen.soc, seen.need
        window = seen.obs[:, max(0, at.prices.stop - self.window_hours):at.prices.stop]
        price = seen.obs[:, at.price_now]
        charge = (soc < need) | (price < np.median(window, axis=1))
        discharge = ~charge & (price > np.percentile(window, 75, axis=1)) & (soc + self.a_min * self.slot_hours > need)
        rate = np.where(charge, self.a_max, np.where(discharge, self.a_min, 0.0))
        return rate.astype(np.float32).reshape(-1, 1)


def _layout(env: FleetEnv) -> dict[str, Any]:
    """An environment's slot length and its state's price history, as the rules take them."""
    return {"slot_hours": env.config.battery.slot_hours, "history_hours": env.config.prices.history_hours}


@dataclass
class DeadlineCharger:
    """What the chargers that read only the deadline share (LeastLaxityPolicy, SpreadPolicy): the maximum rate
    a_max they charge at, and the slot length and state layout read_need reads the need with."""

    a_max: float
    slot_hours: float = 1.0
    history_hours: int | None = None  # the state's price history; set it where the state has more (observe_grid)

    def __post_init__(self) -> None:
        if not self.a_max > 0.0:
            raise ValueError(f"{type(self).__name__} needs a_max > 0, got {self.a_max}")

    @classmethod
    def over(cls, action_space: gym.spaces.Box, slot_hours: float = 1.0, history_hours: int | None = None,
             **extra: Any) -> Self:
        """The charger with an environment's maximum rate (and its state's price history); `extra`: its own
        fields (SpreadPolicy's seed)."""
        return cls(float(action_space.high.max()), slot_hours, history_hours, **extra)

    @classmethod
    def for_env(cls, env: FleetEnv, **extra: Any) -> Self:
        """The charger for an environment: its action bounds, slot length and state layout."""
        return cls.over(env.action_space, **_layout(env), **extra)


@dataclass
class LeastLaxityPolicy(DeadlineCharger):
    """Least laxity first, after ACN-Sim's LLF scheduler, each EV on its own observation: an EV charges as
    late as it can and still reach its SoC^d by its anxiety onset t_x.

    An EV's laxity is how many hours it may still wait: (hours until t_x) - (SoC^d - SoC_t) / a_max. ACN-Sim's
    LLF orders the EVs by it to share a station's capacity; with no limit shared here, each EV waits until its
    laxity runs out. The test that it may not wait this slot is RuleBasedPolicy's need (read_need), so per
    slot an EV
      * charges at a_max when SoC_t < need_t = SoC^d - a_max * max(hours until t_x - slot_hours, 0);
      * else requests exactly 0.
    It never discharges, and ignores prices: it is the deadline part of RuleBasedPolicy alone. A driving
    EV's action is ignored by the environment. Deterministic: `deterministic` is accepted for the Policy
    interface and changes nothing.
    """

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        seen = read_need(obs, self.a_max, self.slot_hours, self.history_hours)
        rate = np.where(seen.must_charge, self.a_max, 0.0)
        return rate.astype(np.float32).reshape(-1, 1)


@dataclass
class SpreadPolicy(DeadlineCharger):
    """Least laxity first randomised (LeastLaxityPolicy): each EV spreads the charging it still needs over
    the slack it has left, at random slots, so that EVs with the same deadline do not all charge in the same
    last slots (least laxity first de-synchronised, the fleet's g_t spread out).

    Per slot an EV draws u_t ~ U[0, 1) and charges at a_max when u_t < p_t, else requests exactly 0, with

        p_t = clip(slots still needed / slots left until t_x, 0, 1),
        slots still needed = max(SoC^d - SoC_t, 0) / (a_max * slot_hours),
        slots left until t_x = (hours until t_x) / slot_hours,

    and p_t = 1 where SoC_t < need_t (read_need: the need cannot wait; from t_x on need_t = SoC^d, so there
    p_t = 1 while SoC_t < SoC^d and 0 once it holds SoC^d), so an EV never charges later than least laxity
    would. It never discharges and ignores prices. Seeded: a numpy Generator from `seed` draws one uniform
    per EV per slot (every EV, whatever its p_t); `deterministic` is accepted for the Policy interface and
    changes nothing (the draws are the policy, as RandomPolicy's).
    """

    seed: int = 0
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.rng = np.random.default_rng(self.seed)

    def probability(self, obs: np.ndarray) -> np.ndarray:
        """p_t per EV, (N,) float64, without drawing."""
        seen = read_need(obs, self.a_max, self.slot_hours, self.history_hours)
        needed = np.maximum(seen.soc_d - seen.soc, 0.0) / (self.a_max * self.slot_hours)
        left = seen.hours_to_onset / self.slot_hours
        with np.errstate(divide="ignore", invalid="ignore"):
            p = np.where(left > 0.0, np.clip(needed / np.where(left > 0.0, left, 1.0), 0.0, 1.0),
                         np.where(needed > 0.0, 1.0, 0.0))
        return np.where(seen.must_charge, 1.0, p)

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        p = self.probability(obs)
        u = self.rng.random(len(p))
        rate = np.where(u < p, self.a_max, 0.0)
        return rate.astype(np.float32).reshape(-1, 1)


@dataclass
class EvalReport:
    """Cumulative test rewards per EV (averaged over EVs) and grid indicators over all test slots."""

    days: int
    first_day: str
    last_day: str
    sum: float
    power: float
    anxiety: float
    grid: float
    sigma_g_mw: float  # std of g_t over every test slot (paper's sigma_g)
    mean_g_mw: float
    v_min_pu: float
    v_max_pu: float
    voltage_violation_slots: int  # slots with some |V| outside [v_min, v_max]
    limit_violation_slots: int  # slots where the grid reports any limit broken: voltages, and branches
    # where the case rates them (case74ds rates none, so there it equals voltage_violation_slots)
    curtailment_mwh: float  # energy the grid refused: 0 in the paper's model, which delivers every
    # request (eq. (15)) and reports a broken limit instead (docs/modeling-choices.md, "Evaluation")
    price_source: str
    day_sums: list[float] = field(default_factory=list)  # per test day: the sum reward per EV (fleet mean)

    def as_dict(self) -> dict[str, float | int | str]:
        return asdict(self)


def sigma_g_decline(sigma_g: float, sigma_g_sac: float) -> float:
    """Table I (b)'s decline ratio: 1 - sigma_g / sigma_g of SAC without the grid reward (NaN if that is 0)."""
    return 1.0 - sigma_g / sigma_g_sac if sigma_g_sac > 0 else float("nan")


def test_days(env: FleetEnv, days: int) -> list[dt.date]:
    pool = list(env.split.test)
    if not 1 <= days <= len(pool):
        raise ValueError(f"--days {days}: the price split holds {len(pool)} test weekdays")
    return pool[:days]


def evaluate(env: FleetEnv, policy: Policy, days: int = 100, seed: int = 10_000,
             trace: list[float] | None = None, deterministic: bool = True) -> EvalReport:
    """Run `policy` on the first `days` held-out weekdays, one one-day episode each (no learning).

    With the world's test_protocol 'continuous' the days run as one simulation: each day starts with
    the SoC and the overnight home session the day before ended with (weekends are skipped: Friday
    night's stay goes on into Monday); 'independent-days' draws each day afresh. EV world seeds are
    `seed + k` for day k either way. `trace`, when given, receives g_t of every slot in order (for plots).
    `deterministic` is passed to `policy.act` (True: a trained agent's deterministic action; False: its
    sampled one; the reference policies act the same either way)."""
    w = env.config.reward
    totals = {k: np.zeros(env.n) for k in ("sum", "power", "anxiety", "grid")}
    g: list[float] = []
    v_lo, v_hi, bad, broken = np.inf, -np.inf, 0, 0
    v_min_limit, v_max_limit = 0.9, 1.1
    grid_net = getattr(env.grid, "network", None)
    if grid_net is not None:
        v_min_limit, v_max_limit = float(grid_net.v_min_pu.min()), float(grid_net.v_max_pu.max())
    chosen = test_days(env, days)
    continuous = env.config.test_protocol == "continuous"
    day_sums: list[float] = []
    for k, day in enumerate(chosen):
        obs = env.reset(seed=seed + k, options={"scenario": OneDay("test", date=day), "carry": continuous and k > 0})
        day_sum = np.zeros(env.n)
        for _ in range(env.n_slots):
            a = requested(policy, obs, deterministic=deterministic)
            obs, r, _, _, info = env.step(np.asarray(a).reshape(-1))
            day_sum += r
            totals["sum"] += r
            totals["power"] += w.lambda_p * info["r_power"]
            totals["anxiety"] += w.lambda_a * info["r_anxiety"]
            totals["grid"] += w.lambda_g * info["r_grid"]
            g.append(float(info["g_mw"]))
            v_lo = min(v_lo, float(info["v_min_pu"]))
            v_hi = max(v_hi, float(info["v_max_pu"]))
            bad += int(info["v_min_pu"] < v_min_limit - 1e-9 or info["v_max_pu"] > v_max_limit + 1e-9)
            broken += int(not info["grid_feasible"])
        day_sums.append(float(day_sum.mean()))
    g_arr = np.asarray(g)
    if trace is not None:
        trace.extend(g)
    return EvalReport(
        days=len(chosen), first_day=str(chosen[0]), last_day=str(chosen[-1]),
        sum=float(totals["sum"].mean()), power=float(totals["power"].mean()),
        anxiety=float(totals["anxiety"].mean()), grid=float(totals["grid"].mean()),
        sigma_g_mw=float(g_arr.std()), mean_g_mw=float(g_arr.mean()), v_min_pu=v_lo, v_max_pu=v_hi,
        voltage_violation_slots=bad, limit_violation_slots=broken, curtailment_mwh=0.0,
        price_source=env.price_source, day_sums=day_sums,
    )


# The seed of a sampled test's action streams (BatchedAgent.seed_test_actions): fixed, so that a sampled
# policy's place depends on its training alone and is reproduced from its checkpoint.
SAMPLED_TEST_SEED = 10_000


def evaluate_trained(env: FleetEnv, agent: Policy, days: int, mode: str = "mean",
                     trace: list[float] | None = None) -> EvalReport:
    """A trained agent's test (`evaluate`) with its test action's mode (RunSpec.test_action): 'mean' its
    deterministic action (the squashed Gaussian's mean, the categorical head's argmax level), 'sample' a
    draw of its policy from action streams seeded with SAMPLED_TEST_SEED and each EV's id alone."""
    if mode not in ("mean", "sample"):
        raise ValueError(f"test action {mode!r}: 'mean' or 'sample'")
    if mode == "sample":
        seed_streams = getattr(agent, "seed_test_actions", None)
        if seed_streams is None:
            raise ValueError("a sampled test needs a trained agent (BatchedAgent)")
        seed_streams(SAMPLED_TEST_SEED)
    return evaluate(env, agent, days, trace=trace, deterministic=mode == "mean")


# The reference policies beside every learned one, in table order.
REFERENCES = ("random", "always-max", "rule-based", "least-laxity", "spread")


def reference_policy(name: str, env: FleetEnv, seed: int) -> Policy:
    """A reference policy by name for an environment: `random` (uniform over its action space, seeded with
    `seed`), `always-max` (every EV charges at the maximum rate), `rule-based` (RuleBasedPolicy),
    `least-laxity` (LeastLaxityPolicy) or `spread` (SpreadPolicy, seeded with `seed`)."""
    if name == "random":
        return RandomPolicy.over(env.action_space, seed)
    if name == "always-max":
        return ConstantPolicy(1.0)
    if name == "rule-based":
        return RuleBasedPolicy.for_env(env)
    if name == "least-laxity":
        return LeastLaxityPolicy.for_env(env)
    if name == "spread":
        return SpreadPolicy.for_env(env, seed=seed)
    raise ValueError(f"unknown reference {name!r}; choose one of {', '.join(REFERENCES)}")


def reference_reports(env: FleetEnv, days: int, seed: int,
                      names: tuple[str, ...] | list[str] = REFERENCES) -> dict[str, EvalReport]:
    """The reference policies `names` (REFERENCES by default) evaluated on the first `days` test days of
    `env`, one after the other in that order; `seed` seeds the random and spread policies."""
    return {name: evaluate(env, reference_policy(name, env, seed), days) for name in names}


def markdown_table(reports: dict[str, EvalReport], reference: str | None = None) -> str:
    """Table I (a) and (b) of the paper, for the given policies; with `reference` (the name of a `sac`
    report), (b) gives each policy's decline of sigma_g against it, 1 - sigma_g / sigma_g(sac)."""
    lines = ["(a) Cumulative average test rewards", "",
             "| | sum reward | power reward | anxiety reward | grid reward |", "|---|---|---|---|---|"]
    for name, r in reports.items():
        lines.append(f"| {name} | {r.sum:.1f} | {r.power:.1f} | {r.anxiety:.1f} | {r.grid:.1f} |")
    ref = reports[reference].sigma_g_mw if reference is not None else None
    lines += ["", "(b) Power change on the RDN", "",
              "| | sigma_g (MW) | " + ("decline vs sac | " if ref is not None else "") + "mean g_t (MW) | min V (pu) "
              "| max V (pu) | voltage violation slots | limit violation slots |",
              "|---|---|---|---|---|---|---|" + ("---|" if ref is not None else "")]
    for name, r in reports.items():
        decline = f" {100.0 * sigma_g_decline(r.sigma_g_mw, ref):.1f} % |" if ref is not None else ""
        lines.append(f"| {name} | {r.sigma_g_mw:.4f} |{decline} {r.mean_g_mw:.4f} | {r.v_min_pu:.4f} "
                     f"| {r.v_max_pu:.4f} | {r.voltage_violation_slots} | {r.limit_violation_slots} |")
    days = next(iter(reports.values()))
    lines += ["", f"{days.days} held-out weekdays {days.first_day} .. {days.last_day}; prices: {days.price_source}"
              + (" (SYNTHETIC, calibrated to ISO-NE Jul 2021 - Jun 2022)" if days.price_source == "synthetic" else "")]
    return "\n".join(lines)
