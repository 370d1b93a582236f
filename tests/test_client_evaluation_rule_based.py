"""The rule-based reference policy (client.evaluation.RuleBasedPolicy): the rule on hand-made observations,
the references file of an experiment completed with it, and the rule on a small fleet's test days."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from client.envs.fleet_env import FleetEnv
from client.envs.grid_link import InProcessGridLink
from client.evaluation import RuleBasedPolicy, reference_reports
from common.ev_world.config import EVWorldConfig
from common.ev_world.spaces import OBS_DIM_EXTRA, action_space

A_MIN, A_MAX = -0.2, 1.0
RULE = RuleBasedPolicy(A_MIN, A_MAX)
H = 48
# The 23 prices before the slot's own, within the last 24 hours: 0..22 (shuffled: order does not matter).
OTHERS = np.random.default_rng(0).permutation(np.arange(23.0))
# With the slot's price p last, the window's median is 11.5 for p >= 12 (11.25 at p = 11.5, 10.95 at
# p = 10.9, 10.5 at p = 2) and its 75th percentile (numpy's linear) 16.25 for p <= 16, 17.0 at p = 17,
# 17.125 at p = 17.5 and 17.25 for p >= 18.
MIDDLE = 14.0  # neither cheap (< median) nor dear (> 75th percentile)
CHEAP, DEAR = 2.0, 22.0


def obs(price: float, soc: float, soc_d: float = 0.8, hours_to_onset: float = 10.0, hours_to_departure: float = 12.0,
        older: float = 0.0, history: int = H, soc_x: float = 0.0) -> np.ndarray:
    """One EV's observation (1, history + 5): the last 24 prices are OTHERS then `price` (the slot's own,
    column history - 1), `older` fills the prices before them."""
    row = np.empty(history + OBS_DIM_EXTRA, dtype=np.float32)
    day = np.append(OTHERS, price)[-history:]
    row[:history] = older
    row[history - len(day):history] = day
    row[history:] = (np.clip(hours_to_departure / 24, 0, 2), np.clip(hours_to_onset / 24, -1, 1), soc, soc_x, soc_d)
    return row[None, :]


def rate(o: np.ndarray, policy: RuleBasedPolicy = RULE) -> float:
    a = policy.act(o, deterministic=True)
    assert a.shape == (1, 1) and a.dtype == np.float32
    return float(a[0, 0])


def test_waits_at_a_middling_price_when_ahead_of_its_need() -> None:
    assert rate(obs(MIDDLE, soc=0.5)) == 0.0
    assert rate(obs(MIDDLE, soc=0.5, hours_to_onset=2.0)) == 0.0  # charging the slot after next still makes 0.8
    assert rate(obs(MIDDLE, soc=0.9, hours_to_onset=-3.0)) == 0.0  # past t_x, above SoC^d: no need to charge
    assert rate(obs(MIDDLE, soc=0.9, hours_to_onset=0.0)) == 0.0


def test_charges_at_the_maximum_when_below_its_need_whatever_the_price() -> None:
    for price in (MIDDLE, DEAR):
        # from t_x on the need is SoC^d itself
        assert rate(obs(price, soc=0.5, soc_d=0.8, hours_to_onset=0.0)) == A_MAX
        assert rate(obs(price, soc=0.5, soc_d=0.8, hours_to_onset=-2.0)) == A_MAX
        assert rate(obs(price, soc=0.79, soc_d=0.8, hours_to_onset=-1.0)) == A_MAX
        # and in the slot before t_x: SoC_{t_x}, the first one eq. (12) judges, is this slot's end
        assert rate(obs(price, soc=0.5, soc_d=0.8, hours_to_onset=1.0)) == A_MAX
    # earlier the need is SoC^d - a_max * (hours to t_x - 1): with a slow charger (0.1 SoC/h) and 2 h left
    # it is 0.7; SoC 0.65 is behind, 0.75 is not
    slow = RuleBasedPolicy(A_MIN, 0.1)
    assert rate(obs(MIDDLE, soc=0.65, soc_d=0.8, hours_to_onset=2.0), slow) == pytest.approx(0.1)
    assert rate(obs(MIDDLE, soc=0.75, soc_d=0.8, hours_to_onset=2.0), slow) == 0.0
    assert rate(obs(MIDDLE, soc=0.45, soc_d=0.8, hours_to_onset=5.0), slow) == 0.0  # need 0.4
    assert rate(obs(MIDDLE, soc=0.45, soc_d=0.8, hours_to_onset=4.0), slow) == pytest.approx(0.1)  # need 0.5


def test_charges_at_the_maximum_at_a_cheap_hour_of_the_last_24() -> None:
    assert rate(obs(CHEAP, soc=0.9)) == A_MAX
    assert rate(obs(CHEAP, soc=1.0, hours_to_onset=-1.0)) == A_MAX
    assert rate(obs(10.9, soc=0.9)) == A_MAX  # just below the median (10.95)
    assert rate(obs(11.5, soc=0.9)) == 0.0  # just above it (11.25)
    # the window is the last 24 prices only: over all 48, a day before of higher prices would make the
    # middling price cheap, and one of lower prices would make it dear
    assert rate(obs(MIDDLE, soc=0.9, older=100.0)) == 0.0
    assert rate(obs(MIDDLE, soc=0.9, older=-100.0)) == 0.0


def test_discharges_at_a_dear_hour_only_when_it_stays_above_its_need() -> None:
    assert rate(obs(DEAR, soc=0.9)) == pytest.approx(A_MIN)
    assert rate(obs(17.5, soc=0.9)) == pytest.approx(A_MIN)  # just above the 75th percentile (17.125)
    assert rate(obs(17.0, soc=0.9)) == 0.0  # at it (17.0): not dear
    # past t_x with SoC^d 0.8: SoC 0.9 would fall to 0.7, below the need, so it waits; SoC 1.0 falls to 0.8,
    # above SoC^d 0.75
    assert rate(obs(DEAR, soc=0.9, soc_d=0.8, hours_to_onset=-1.0)) == 0.0
    assert rate(obs(DEAR, soc=1.0, soc_d=0.75, hours_to_onset=-1.0)) == pytest.approx(A_MIN)
    assert rate(obs(DEAR, soc=0.9, soc_d=0.8, hours_to_onset=1.0)) == 0.0  # the slot before t_x: the same
    # before that the need is lower: with a slow 0.1 SoC/h charger, 2 h before SoC^d 0.8 it is 0.7
    slow = RuleBasedPolicy(A_MIN, 0.1)
    assert rate(obs(DEAR, soc=0.95, soc_d=0.8, hours_to_onset=2.0), slow) == pytest.approx(A_MIN)  # 0.75 > 0.7
    assert rate(obs(DEAR, soc=0.85, soc_d=0.8, hours_to_onset=2.0), slow) == 0.0  # 0.65 < 0.7 <= 0.85
    # the discharge is the action's lower bound
    deep = RuleBasedPolicy(-0.5, A_MAX)
    assert rate(obs(DEAR, soc=0.9), deep) == pytest.approx(-0.5)
    assert rate(obs(DEAR, soc=0.45, soc_d=0.0, hours_to_onset=-1.0), deep) == 0.0  # would fall below 0
    assert rate(obs(DEAR, soc=0.9, soc_d=0.5, hours_to_onset=-1.0), deep) == 0.0  # 0.4 < 0.5
    assert rate(obs(DEAR, soc=0.9, soc_d=0.3, hours_to_onset=-1.0), deep) == pytest.approx(-0.5)  # 0.4 > 0.3


def test_a_batch_gets_one_rate_per_ev_in_order_and_other_history_lengths_work() -> None:
    batch = np.vstack([obs(MIDDLE, 0.5), obs(CHEAP, 0.9), obs(DEAR, 0.9), obs(DEAR, 0.3, hours_to_onset=0.0)])
    a = RULE.act(batch)
    assert a.shape == (4, 1) and a.dtype == np.float32
    np.testing.assert_array_equal(a[:, 0], np.float32([0.0, A_MAX, A_MIN, A_MAX]))
    assert RULE.act(batch, deterministic=False).tolist() == a.tolist()  # deterministic either way
    assert rate(obs(CHEAP, 0.9, history=24)) == A_MAX  # H = 24: the whole history is the window
    assert rate(obs(DEAR, 0.9, history=30)) == pytest.approx(A_MIN)
    assert rate(obs(MIDDLE, 0.9, history=30, older=100.0)) == 0.0
    policy = RuleBasedPolicy.over(action_space(-0.3, 0.8))
    assert (policy.a_min, policy.a_max) == (pytest.approx(-0.3), pytest.approx(0.8))
    assert rate(obs(CHEAP, 0.9), policy) == pytest.approx(0.8)
    assert rate(obs(DEAR, 0.9), policy) == pytest.approx(-0.3)
    with pytest.raises(ValueError, match="observations must be"):
        RULE.act(np.zeros((2, OBS_DIM_EXTRA), dtype=np.float32))
    with pytest.raises(ValueError, match="a_min < 0 < a_max"):
        RuleBasedPolicy(0.1, 1.0)


def small_world() -> EVWorldConfig:
    base = EVWorldConfig(preset="table-i")
    return base.model_copy(update={"fleet": base.fleet.model_copy(update={"num_evs": 4})})


def test_on_a_small_fleet_the_rule_is_finite_and_no_more_anxious_than_random() -> None:
    world = small_world()
    env = FleetEnv(world, InProcessGridLink(world.fleet.case))
    reports = reference_reports(env, 2, 0, ("rule-based", "random"))
    rule, rnd = reports["rule-based"], reports["random"]
    for r in (rule, rnd):
        assert r.days == 2 and all(math.isfinite(v) for v in (r.sum, r.power, r.anxiety, r.grid, r.sigma_g_mw))
    assert rule.anxiety >= rnd.anxiety, (rule.anxiety, rnd.anxiety)
    # The rule's actions in the environment are its three rates only, and they follow the observation.
    o = env.reset(seed=10_000, options={"date": env.split.test[0]})
    seen: set[float] = set()
    for _ in range(env.n_slots):
        a = RuleBasedPolicy.over(env.action_space).act(o)
        seen |= set(np.round(a[:, 0].astype(np.float64), 6).tolist())
        o, *_ = env.step(a.reshape(-1))
    assert seen <= {round(float(env.action_space.low[0]), 6), 0.0, 1.0} and len(seen) >= 2


def test_a_references_file_without_the_rule_is_completed_not_redone(tmp_path: Path) -> None:
    from client.evaluation import REFERENCES
    from fedv2g.experiment import write_references
    from fedv2g.results import read_eval

    assert REFERENCES[:3] == ("random", "always-max", "rule-based")  # the rule, then the deadline references
    path = tmp_path / "runs" / "references-seed0.json"
    path.parent.mkdir(parents=True)
    old = {"random": {"sum": -1.0, "marker": "kept"}, "always-max": {"sum": -2.0, "marker": "kept"}}
    path.write_text(json.dumps(old))
    assert write_references("tiny", 0, tmp_path) == path
    refs = read_eval(path).policies
    assert list(refs) == list(REFERENCES)
    assert refs["random"] == old["random"] and refs["always-max"] == old["always-max"]  # not re-evaluated
    assert refs["rule-based"]["days"] == 3 and math.isfinite(refs["rule-based"]["sum"])
    stamp = path.stat().st_mtime_ns
    write_references("tiny", 0, tmp_path)  # complete: left alone
    assert path.stat().st_mtime_ns == stamp
