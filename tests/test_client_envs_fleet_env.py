"""EVEnv / FleetEnv / FleetParallelEnv on case74ds: API checks, determinism, rewards, bad input."""

from __future__ import annotations

import datetime as dt
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from client.envs import EVEnv, FleetEnv, FleetParallelEnv, InProcessGridLink, OneDay, WeekdayTrip
from common.ev_world import battery as em
from common.ev_world.config import BatteryConfig, EVWorldConfig, PriceConfig

# Synthetic prices keep these tests apart from the price files; the price tests cover the real ones.
CFG = EVWorldConfig(prices=PriceConfig(source="synthetic"))
# The hand checks of one slot's rewards judge anxiety at the slot's end (tests/test_common_ev_readings.py checks
# both readings of eqs. (12)-(13) against the sessions).
SLOT_END = CFG.model_copy(update={"reward": CFG.reward.model_copy(update={"anxiety_judged": "slot-end"})})


@pytest.fixture(scope="module")
def grid():
    return InProcessGridLink("case74ds")


@pytest.fixture(scope="module")
def fleet(grid):
    return FleetEnv(CFG, grid=grid)


def rollout(env: FleetEnv, seed: int, actions: np.ndarray):
    obs = [env.reset(seed=seed)]
    rew, infos = [], []
    for t in range(env.n_slots):
        o, r, _, _, info = env.step(actions[t])
        obs.append(o)
        rew.append(r)
        infos.append(info)
    return np.array(obs), np.array(rew), infos


def test_spaces_match_the_agents_contract(fleet):
    assert fleet.observation_space.shape == (53,) and fleet.observation_space.dtype == np.float32
    assert fleet.action_space.shape == (1,) and fleet.action_space.dtype == np.float32
    assert fleet.action_space.low[0] == np.float32(-0.2) and fleet.action_space.high[0] == np.float32(1.0)
    obs = fleet.reset(seed=0)
    assert obs.shape == (30, 53) and obs.dtype == np.float32
    assert all(fleet.observation_space.contains(o) for o in obs)


def test_check_env_passes(grid, fleet):
    env = EVEnv(CFG, ev_index=4, grid=grid, prices=fleet.prices)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's advice on asymmetric / unbounded Boxes
        check_env(env, skip_render_check=True)


def test_pettingzoo_parallel_api(grid, fleet):
    from pettingzoo.test import parallel_api_test

    parallel_api_test(FleetParallelEnv(FleetEnv(CFG, grid=grid, prices=fleet.prices)), num_cycles=30)


def test_same_seed_same_episode_bit_for_bit(grid, fleet):
    other = FleetEnv(CFG, grid=grid, prices=fleet.prices)
    acts = np.random.default_rng(3).uniform(-0.2, 1.0, size=(24, 30))
    o1, r1, i1 = rollout(fleet, 11, acts)
    o2, r2, i2 = rollout(other, 11, acts)
    assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
    assert all(np.array_equal(a["r_grid"], b["r_grid"]) for a, b in zip(i1, i2, strict=True))
    o3, r3, _ = rollout(fleet, 12, acts)
    assert not np.array_equal(o1, o3)


def test_ev_alone_is_the_same_ev_as_in_the_fleet(grid, fleet):
    acts = np.random.default_rng(5).uniform(-0.2, 1.0, size=(24, 30))
    fo, fr, fi = rollout(fleet, 21, acts)
    single = EVEnv(CFG, ev_index=7, grid=grid, prices=fleet.prices)
    obs, _ = single.reset(seed=21)
    assert np.array_equal(obs, fo[0, 7])
    for t in range(24):
        obs, r, _, trunc, info = single.step(acts[t, 7:8])
        assert np.array_equal(obs, fo[t + 1, 7])
        # Alone on the network g_t = g_i,t, so the grid reward vanishes; the rest is the fleet's EV 7.
        assert info["r_grid"] == 0.0
        assert info["r_power"] == fi[t]["r_power"][7] and info["r_anxiety"] == fi[t]["r_anxiety"][7]
    assert trunc


@pytest.fixture(scope="module")
def fleet_slot_end(grid):
    return FleetEnv(SLOT_END, grid=grid)


def test_rewards_are_the_equations_of_the_slot(fleet_slot_end):
    env = fleet_slot_end
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    w = CFG.reward
    for t in range(24):
        soc = env._soc.copy()
        plugged = env._plugged[t]
        a_req = rng.uniform(-0.3, 1.2, 30)
        _, r, _, _, info = env.step(a_req)
        a_ok = np.clip(a_req, -0.2, 1.0)
        a_ok = np.where(np.abs(a_ok) < CFG.battery.min_rate, 0.0, a_ok)  # below the pile's minimum: idle
        a = np.where(plugged, np.clip(a_ok, -soc, 1 - soc), 0.0)
        np.testing.assert_array_equal(info["a_applied"], a)
        np.testing.assert_array_equal(info["a_requested"], a_req)
        want_soc = np.where(plugged, soc + a, np.maximum(soc - 0.05, 0.0))
        np.testing.assert_allclose(info["soc"], want_soc, atol=1e-15)
        assert np.all((info["soc"] >= 0) & (info["soc"] <= 1))
        np.testing.assert_allclose(info["power_mw"], em.ev_power_mw(a, 0.03, 0.98, 0.98))
        np.testing.assert_allclose(info["r_power"], np.where(plugged, -info["price_norm"] * a, 0.0))
        d = info["g_mw"] - info["g_i_mw"]
        want_g = np.where(a > 0, -np.maximum(d, 0), np.where(a < 0, np.minimum(d, 0), 0.0))
        np.testing.assert_allclose(info["r_grid"], want_g)
        np.testing.assert_allclose(info["r_anxiety"], 36 * info["r_time_anxiety"] + 16 * info["r_range_anxiety"])
        np.testing.assert_allclose(
            r, w.lambda_p * info["r_power"] + w.lambda_a * info["r_anxiety"] + w.lambda_g * info["r_grid"])
        np.testing.assert_array_equal(r, info["r_sum"])
        # range anxiety only for EVs that leave at the end of this slot
        leaving = plugged & (env._td[t] == t + 1)
        gap = np.maximum(env._b1[t] - info["soc"], 0.0)
        np.testing.assert_allclose(info["r_range_anxiety"], np.where(leaving, -(gap**2), 0.0))


def test_time_anxiety_hand_checked_slot(fleet_slot_end):
    env = fleet_slot_end
    env.reset(seed=4)
    # find an EV and slot inside [t_x, t_d) at the slot's end, and check eq. (12) from eq. (10) by hand
    for t in range(24):
        k = np.flatnonzero(env._plugged[t] & (env._tx[t] <= t + 1) & (t + 1 < env._td[t]))
        if k.size:
            break
    else:
        pytest.skip("no anxious EV in this episode")
    i = int(k[0])
    sess = env.sessions
    j = int(np.flatnonzero((sess.t_a[i] <= t) & (t < sess.t_d[i]))[0])
    ta, td, b1, b2 = sess.t_a[i, j], sess.t_d[i, j], sess.beta1[i, j], sess.beta2[i, j]
    for _ in range(t):
        env.step(np.zeros(30))
    soc = env._soc[i]
    _, _, _, _, info = env.step(np.zeros(30))
    sx = b1 * (np.exp(-b2 * (t + 1 - ta) / (td - ta)) - 1) / (np.exp(-b2) - 1)
    assert info["r_time_anxiety"][i] == pytest.approx(-max(sx - soc, 0.0) ** 2, rel=1e-12, abs=1e-15)


def test_observation_fields(fleet):
    obs = fleet.reset(seed=9)
    lay = fleet.layout
    assert (lay.history_hours, lay.dim) == (48, 53)
    np.testing.assert_allclose(obs[:, lay.soc], fleet._soc.astype(np.float32))
    np.testing.assert_allclose(obs[:, lay.soc_d], fleet._b1[0].astype(np.float32))
    np.testing.assert_allclose(obs[:, lay.departure], np.clip(fleet._td[0] / 24.0, 0, 2).astype(np.float32))
    # the last state price is the slot's own price xi_0
    np.testing.assert_allclose(obs[:, lay.price_now], fleet._xi[0].astype(np.float32))
    socs = obs[:, [lay.soc, lay.soc_x, lay.soc_d]]
    assert np.all((socs >= 0) & (socs <= 1))


def test_drivers_follow_the_paper(fleet):
    fleet.reset(seed=2)
    assert np.bincount(fleet.kind).tolist() == [18, 6, 6]
    assert len(set(fleet.home.tolist())) == 30 and np.all(fleet.home != fleet.office)
    s = fleet.sessions
    assert np.all(s.t_a < s.t_d) and np.all(s.t_d[:, :-1] < s.t_a[:, 1:])  # ordered, trips in between
    assert np.all((s.t_x >= s.t_a) & (s.t_x < s.t_d))
    assert np.all((s.beta2 >= 6) & (s.beta2 <= 12))
    for k, (lo, hi) in enumerate([(0.85, 0.95), (0.85, 0.9), (0.9, 0.95)]):
        b1 = s.beta1[fleet.kind == k]
        assert np.all((b1 >= lo) & (b1 <= hi))
        trips = (s.t_a[:, 1:] - s.t_d[:, :-1])[fleet.kind == k]
        assert trips.min() >= max(1, round(CFG.drivers.kinds[k].trip_hours_range[0]))
    assert np.all((fleet._soc >= 0) & (fleet._soc <= 0.95))


def test_five_weekday_trip(grid, fleet):
    env = FleetEnv(CFG, grid=grid, prices=fleet.prices, scenario=WeekdayTrip())
    env.reset(seed=1)
    assert env.n_slots == 120 and env.start_date.weekday() == 0
    soc = env._soc.copy()
    for t in range(120):
        _, _, term, trunc, info = env.step(np.zeros(30))
        driving = ~info["plugged"]
        np.testing.assert_allclose(info["soc"][driving], np.maximum(soc[driving] - 0.05, 0))
        np.testing.assert_allclose(info["driving_shortfall"], np.where(driving, np.maximum(0.05 - soc, 0), 0))
        soc = info["soc"]
        assert trunc.all() == (t == 119) and not term.any()
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(30))


def test_test_day_and_bad_date(grid, fleet):
    d = fleet.split.test[0]
    fleet.reset(seed=0, options={"date": d})
    assert fleet.start_date == d
    with pytest.raises(ValueError, match="not a train weekday"):
        fleet.reset(seed=0, options={"scenario": OneDay(date=dt.date(2021, 7, 3))})


def test_bad_actions(grid, fleet):
    fleet.reset(seed=0)
    a = np.zeros(30)
    a[3] = np.nan
    with pytest.raises(ValueError, match=r"action\[3\] = nan is not finite"):
        fleet.step(a)
    a[3] = -np.inf
    with pytest.raises(ValueError, match=r"action\[3\] = -inf is not finite"):
        fleet.step(a)
    with pytest.raises(ValueError, match="29 values for 30 EVs"):
        fleet.step(np.zeros(29))
    strict = FleetEnv(CFG.model_copy(update={"battery": BatteryConfig(out_of_range_action="error")}),
                      grid=grid, prices=fleet.prices)
    strict.reset(seed=0)
    with pytest.raises(ValueError, match=r"action\[0\] = 1.5 is outside the allowed range"):
        strict.step(np.r_[1.5, np.zeros(29)])
    # default: clip, reported as requested vs applied
    fleet.reset(seed=0)
    plugged = fleet._plugged[0]
    _, _, _, _, info = fleet.step(np.full(30, 7.0))
    assert info["a_requested"][0] == 7.0
    assert np.all(info["a_applied"][plugged] <= 1.0) and np.all(info["a_applied"][~plugged] == 0)


def test_real_prices_label(grid):
    env = FleetEnv(EVWorldConfig(prices=PriceConfig(source="auto")), grid=grid)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(30))
    assert info["price_source"] == ("synthetic" if env.prices.report.synthetic else "isone")


def test_request_below_the_piles_minimum_is_idle():
    from common.ev_world.config import BatteryConfig, EVWorldConfig

    env = FleetEnv(CFG.model_copy(update={"battery": BatteryConfig(min_rate=0.05)}), grid=InProcessGridLink())
    env.reset(seed=4)
    t = next(t for t in range(24) if env._plugged[t].sum() >= 2 and (env._soc[env._plugged[t]] < 0.9).all()
             or t == 23)
    for _ in range(t):
        env.step(np.zeros(30))
    k = np.flatnonzero(env._plugged[t] & (env._soc < 0.9))[:2]
    a_req = np.zeros(30)
    a_req[k] = [0.049, -0.049]
    _, _, _, _, info = env.step(a_req)
    assert np.all(info["a_applied"][k] == 0.0) and np.all(info["r_grid"][k] == 0.0)
    assert np.all(info["power_mw"][k] == 0.0)
    literal = EVWorldConfig(battery=BatteryConfig(min_rate=0.0))
    env0 = FleetEnv(literal, grid=InProcessGridLink())
    env0.reset(seed=4)
    for _ in range(t):
        env0.step(np.zeros(30))
    _, _, _, _, info0 = env0.step(a_req)
    assert np.all(info0["a_applied"][k] == [0.049, -0.049])


def test_the_layout_places_every_part_of_the_observation(fleet):
    lay, space = fleet.layout, fleet.observation_space
    parts = [lay.prices, lay.ev]
    assert (parts[0].stop, parts[1].start, parts[1].stop, lay.dim) == (48, 48, 53, 53) and lay.grid.stop == lay.dim
    assert [lay.departure, lay.onset, lay.soc, lay.soc_x, lay.soc_d] == list(range(lay.ev.start, lay.ev.stop))
    assert lay.price_now == lay.prices.stop - 1
    np.testing.assert_array_equal(space.low[lay.ev], np.float32([0, -1, 0, 0, 0]))
    assert np.all(np.isinf(space.low[lay.prices]))
    with pytest.raises(ValueError, match="observe_grid"):
        _ = lay.g_fleet
