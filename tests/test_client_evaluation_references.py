"""The deadline references (client.evaluation.LeastLaxityPolicy, SpreadPolicy): least laxity first and its
randomised spread on hand-made observations, on a small fleet's test days, in the reference reports and the
references file of an experiment; and `deterministic` passed through `requested` and `evaluate`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from client.envs.fleet_env import FleetEnv
from client.envs.grid_link import InProcessGridLink
from client.evaluation import (
    REFERENCES,
    LeastLaxityPolicy,
    RuleBasedPolicy,
    SpreadPolicy,
    evaluate,
    reference_policy,
    reference_reports,
    requested,
)
from common.ev_world.config import EVWorldConfig
from common.ev_world.spaces import OBS_DIM_EXTRA, action_space

A_MIN, A_MAX = -0.2, 1.0
SLOW = 0.1  # a slow charger: 0.1 SoC per hour, so a need of 0.3 is three slots
H = 48


def obs(soc: float, soc_d: float = 0.8, hours_to_onset: float = 10.0, hours_to_departure: float = 12.0,
        price: float = 0.0, history: int = H) -> np.ndarray:
    """One EV's observation (1, history + 5), every price `price`."""
    row = np.full(history + OBS_DIM_EXTRA, price, dtype=np.float32)
    row[history:] = (np.clip(hours_to_departure / 24, 0, 2), np.clip(hours_to_onset / 24, -1, 1), soc, 0.0, soc_d)
    return row[None, :]


def many(n: int = 2000, seed: int = 0) -> np.ndarray:
    """n random observations over the ranges the environment gives (prices, SoC, SoC^d, t_x from -24 to 24 h
    on whole hours)."""
    rng = np.random.default_rng(seed)
    rows = np.vstack([obs(float(rng.uniform(0, 1)), float(rng.uniform(0.3, 1)), float(rng.integers(-24, 25)),
                          price=0.0) for _ in range(n)])
    rows[:, :H] = rng.normal(0, 1, (n, H))
    return rows


def test_least_laxity_waits_with_slack_and_charges_at_the_maximum_when_the_need_bites() -> None:
    llf = LeastLaxityPolicy(A_MAX)
    slow = LeastLaxityPolicy(SLOW)
    for price in (-3.0, 0.0, 3.0):  # prices change nothing
        a = llf.act(obs(0.5, hours_to_onset=10.0, price=price))
        assert a.shape == (1, 1) and a.dtype == np.float32
        assert a[0, 0] == 0.0 and not np.signbit(a[0, 0])  # exactly 0, not a small or negative rate
        assert llf.act(obs(0.5, hours_to_onset=1.0, price=price))[0, 0] == A_MAX  # the slot before t_x
        assert llf.act(obs(0.5, hours_to_onset=0.0, price=price))[0, 0] == A_MAX  # from t_x on: need SoC^d
        assert llf.act(obs(0.79, hours_to_onset=-3.0, price=price))[0, 0] == A_MAX
        assert llf.act(obs(0.9, hours_to_onset=-3.0, price=price))[0, 0] == 0.0  # past t_x, holding SoC^d
    # 0.3 to go at 0.1 per hour: need_t = 0.8 - 0.1 * (hours to t_x - 1)
    assert slow.act(obs(0.55, hours_to_onset=4.0))[0, 0] == 0.0  # need 0.5
    assert slow.act(obs(0.55, hours_to_onset=3.0))[0, 0] == np.float32(SLOW)  # need 0.6
    assert slow.act(obs(0.45, hours_to_onset=5.0))[0, 0] == 0.0  # need 0.4
    assert slow.act(obs(0.45, hours_to_onset=4.0))[0, 0] == np.float32(SLOW)  # need 0.5


def test_least_laxity_is_the_rule_based_deadline_test_alone_and_never_discharges() -> None:
    o = many()
    llf = LeastLaxityPolicy(A_MAX).act(o)[:, 0]
    assert set(llf.tolist()) == {0.0, A_MAX}  # never discharges; both rates occur
    rule = RuleBasedPolicy(A_MIN, A_MAX).act(o)[:, 0]
    assert np.all(rule[llf == A_MAX] == A_MAX)  # where its need bites, the rule charges too
    # the rule charges beyond that only at a cheap hour, and discharges only where least laxity waits
    assert np.any((rule == A_MAX) & (llf == 0.0)) and np.all(llf[rule == np.float32(A_MIN)] == 0.0)
    np.testing.assert_array_equal(LeastLaxityPolicy(A_MAX).act(o, deterministic=False)[:, 0], llf)
    policy = LeastLaxityPolicy.over(action_space(-0.3, 0.8))
    assert policy.a_max == pytest.approx(0.8)
    assert policy.act(obs(0.5, hours_to_onset=0.0))[0, 0] == pytest.approx(0.8)
    with pytest.raises(ValueError, match="observations must be"):
        policy.act(np.zeros((2, OBS_DIM_EXTRA), dtype=np.float32))
    with pytest.raises(ValueError, match="a_max > 0"):
        LeastLaxityPolicy(0.0)


def test_spread_spreads_the_need_over_the_slack_and_is_certain_where_the_need_bites() -> None:
    spread = SpreadPolicy(SLOW)
    # 0.3 to go at 0.1 per slot: 3 slots of charging in the 10 left until t_x
    assert spread.probability(obs(0.5, hours_to_onset=10.0))[0] == pytest.approx(0.3)
    assert spread.probability(obs(0.5, hours_to_onset=6.0))[0] == pytest.approx(0.5)
    assert spread.probability(obs(0.9, hours_to_onset=6.0))[0] == 0.0  # above SoC^d: nothing to do
    assert spread.probability(obs(0.8, hours_to_onset=-2.0))[0] == 0.0  # past t_x, holding SoC^d
    # the need bites (least laxity would charge): certain; at and past t_x below SoC^d too
    for soc, onset in ((0.5, 3.0), (0.45, 4.0), (0.5, 1.0), (0.5, 0.0), (0.79, -5.0)):
        assert spread.probability(obs(soc, hours_to_onset=onset))[0] == 1.0
        assert all(spread.act(obs(soc, hours_to_onset=onset))[0, 0] == np.float32(SLOW) for _ in range(50))
    # a fast charger: 0.3 to go is 0.3 slots, in 10 slots p = 0.03
    assert SpreadPolicy(A_MAX).probability(obs(0.5, hours_to_onset=10.0))[0] == pytest.approx(0.03)
    # the draws follow p: about 30 % of 4000 EVs with p = 0.3 charge, and each request is a_max or exactly 0
    a = SpreadPolicy(SLOW, seed=1).act(np.repeat(obs(0.5, hours_to_onset=10.0), 4000, axis=0))
    assert a.shape == (4000, 1) and a.dtype == np.float32
    assert set(a[:, 0].tolist()) == {0.0, np.float32(SLOW)} and not np.any(np.signbit(a))
    assert abs(float(np.mean(a[:, 0] > 0)) - 0.3) < 0.03
    with pytest.raises(ValueError, match="a_max > 0"):
        SpreadPolicy(-1.0)


def test_spread_is_seeded_never_later_than_least_laxity_and_never_discharges() -> None:
    o = many(500, seed=1)

    def acts(seed: int) -> np.ndarray:
        policy = SpreadPolicy(A_MAX, seed=seed)
        return np.hstack([policy.act(o) for _ in range(5)])  # five slots in a row: one draw per EV per slot

    first = acts(7)
    np.testing.assert_array_equal(first, acts(7))  # the same seed: the same requests
    assert not np.array_equal(first, acts(8))  # another seed: others
    # the Generator's stream: one uniform per EV per slot, u < p charges
    rng, p = np.random.default_rng(7), SpreadPolicy(A_MAX).probability(o)
    np.testing.assert_array_equal(first, np.hstack([np.where(rng.random(len(o)) < p, A_MAX, 0.0)[:, None]
                                                    for _ in range(5)]).astype(np.float32))
    llf = LeastLaxityPolicy(A_MAX).act(o)
    assert np.all(first[llf[:, 0] == A_MAX] == A_MAX)  # where least laxity charges, so does the spread
    assert set(first.ravel().tolist()) == {0.0, A_MAX}
    assert SpreadPolicy(A_MAX, seed=7).act(o, deterministic=True).tolist() == first[:, :1].tolist()


def small_env(n: int = 8) -> FleetEnv:
    base = EVWorldConfig(preset="table-i")
    world = base.model_copy(update={"fleet": base.fleet.model_copy(update={"num_evs": n})})
    return FleetEnv(world, InProcessGridLink(world.fleet.case))


def day_of(env: FleetEnv, policy: LeastLaxityPolicy | SpreadPolicy, day: int) -> tuple[np.ndarray, np.ndarray]:
    """The applied rates (slots, N) and the spread's p_t (or 0) of one test day from a fresh start."""
    o = env.reset(seed=10_000 + day, options={"date": env.split.test[day]})
    rates, ps = [], []
    for _ in range(env.n_slots):
        ps.append(policy.probability(o) if isinstance(policy, SpreadPolicy) else np.zeros(env.n))
        o, _, _, _, info = env.step(policy.act(o).reshape(-1))
        rates.append(info["a_applied"])
    return np.asarray(rates), np.asarray(ps)


def test_on_a_small_fleet_the_spread_charges_about_the_slots_least_laxity_does_at_other_times() -> None:
    env = small_env()
    llf, spread = LeastLaxityPolicy.for_env(env), SpreadPolicy.for_env(env, seed=3)
    assert (llf.a_max, spread.a_max) == (float(env.action_space.high.max()),) * 2
    assert spread.slot_hours == env.config.battery.slot_hours == llf.slot_hours
    assert spread.history_hours == env.config.prices.history_hours == llf.history_hours
    late = np.concatenate([day_of(env, llf, d)[0] for d in range(2)])
    early, early_p = (np.concatenate(parts) for parts in zip(*(day_of(env, spread, d) for d in range(2)), strict=True))
    assert np.all(late >= 0.0) and np.all(early >= 0.0)  # no discharge
    n_late, n_early = int(np.sum(late > 0)), int(np.sum(early > 0))
    assert n_late >= 10, n_late  # the days hold needs to charge for
    # both charge the EVs' needs: about the same number of slots (least laxity exactly the needed ones; the
    # spread's may differ by a slot where a full battery or a departure cuts a charge), at other times
    assert abs(n_early - n_late) <= 0.2 * n_late + 2, (n_early, n_late)
    assert not np.array_equal(late > 0, early > 0)
    assert np.any((early > 0) & (early_p < 1.0))  # some charges where the need could still wait
    # and the draws follow p on the environment's own observations
    expected, spread_sd = float(early_p.sum()), float(np.sqrt(np.sum(early_p * (1 - early_p))))
    assert abs(n_early - expected) <= 4 * spread_sd + 2, (n_early, expected, spread_sd)


def test_both_are_reference_policies_in_the_reports() -> None:
    assert REFERENCES == ("random", "always-max", "rule-based", "least-laxity", "spread")
    env = small_env(4)
    assert isinstance(reference_policy("least-laxity", env, 0), LeastLaxityPolicy)
    chosen = reference_policy("spread", env, 5)
    assert isinstance(chosen, SpreadPolicy) and chosen.seed == 5
    reports = reference_reports(env, 1, 0)
    assert list(reports) == list(REFERENCES)
    for name in ("least-laxity", "spread"):
        r = reports[name]
        assert r.days == 1 and all(math.isfinite(v) for v in (r.sum, r.power, r.anxiety, r.grid, r.sigma_g_mw))
    again = reference_reports(env, 1, 0, ("spread",))["spread"]
    assert again.sum == reports["spread"].sum  # the run's seed seeds it
    assert reference_reports(env, 1, 1, ("spread",))["spread"].sum != reports["spread"].sum


class Recorder:
    """A policy that records the `deterministic` it is asked with."""

    def __init__(self) -> None:
        self.asked: list[bool] = []

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        self.asked.append(deterministic)
        return np.zeros((len(obs), 1), dtype=np.float32)


def test_requested_and_evaluate_pass_deterministic_through() -> None:
    policy = Recorder()
    requested(policy, obs(0.5))
    requested(policy, obs(0.5), deterministic=False)
    assert policy.asked == [True, False]
    env = small_env(4)
    for flag, want in ((None, True), (True, True), (False, False)):
        policy = Recorder()
        evaluate(env, policy, 1) if flag is None else evaluate(env, policy, 1, deterministic=flag)
        assert policy.asked == [want] * env.n_slots


def test_a_references_file_of_the_first_three_is_completed_with_the_two(tmp_path: Path) -> None:
    from fedv2g.experiment import write_references
    from fedv2g.results import read_eval

    path = tmp_path / "runs" / "references-seed0.json"
    path.parent.mkdir(parents=True)
    old = {name: {"sum": -1.0 - k, "marker": "kept"} for k, name in enumerate(REFERENCES[:3])}
    path.write_text(json.dumps(old))
    assert write_references("tiny", 0, tmp_path) == path
    refs = read_eval(path).policies
    assert list(refs) == list(REFERENCES)
    assert all(refs[name] == old[name] for name in old)  # not re-evaluated
    for name in ("least-laxity", "spread"):
        assert refs[name]["days"] == 3 and math.isfinite(refs[name]["sum"])
