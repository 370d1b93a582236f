"""The clairvoyant reference: its upper bound bounds every schedule, its plan is scored by the environment."""

from __future__ import annotations

import numpy as np
import pytest

from client.envs.fleet_env import FleetEnv
from client.envs.grid_link import InProcessGridLink
from client.evaluation import ConstantPolicy, evaluate, reference_reports
from common.ev_world.config import world_config
from common.ev_world.scenarios import OneDay
from fedv2g.clairvoyant import TANGENTS, ClairvoyantPolicy, plan_day, plan_ev, reference_report

DAYS = 2


@pytest.fixture(scope="module")
def env() -> FleetEnv:
    return FleetEnv(world_config("table-i", fleet={"num_evs": 6}), InProcessGridLink())


def _first_test_day(env: FleetEnv, k: int = 0):
    return env.reset(seed=10_000 + k, options={"scenario": OneDay("test", date=env.split.test[k])})


def test_grid_free_plan_earns_its_program_value(env: FleetEnv) -> None:
    """The LP's objective is what the environment pays the LP's own schedule, less the grid reward:
    the program models eqs. (5), (11)-(14) as the environment computes them (up to the tangents' error)."""
    _first_test_day(env)
    problem = env.day_problem()
    plans = [plan_ev(problem, i, env.config) for i in range(env.n)]
    rates = np.stack([p.rate for p in plans], axis=1)
    w = env.config.reward
    earned = np.zeros(env.n)
    for t in range(env.n_slots):
        _, _, _, _, info = env.step(rates[t])
        earned += w.lambda_p * info["r_power"] + w.lambda_a * info["r_anxiety"]
        assert np.allclose(info["a_applied"], rates[t], atol=1e-6), "the plan leaves SoC's bounds"
        assert not info["driving_shortfall"].any()
    value = np.array([p.objective for p in plans])
    # Tangents h apart under-estimate gap^2 by at most h^2 / 4 in each judged slot.
    h = TANGENTS[1] - TANGENTS[0]
    slack = w.lambda_a * (w.kappa_ta * problem.time_anxiety.sum(0) + w.kappa_ra * problem.range_anxiety.sum(0))
    assert np.all(value >= earned - 1e-7)
    assert np.all(value - earned <= slack * h**2 / 4 + 1e-7)


def test_upper_bound_bounds_every_policy_and_the_plan_beats_random(env: FleetEnv) -> None:
    report = reference_report(env, DAYS, sweeps=2)
    others = {name: r.sum for name, r in reference_reports(env, DAYS, 0).items()}
    others["idle"] = evaluate(env, ConstantPolicy(0.0), DAYS).sum
    for name, value in others.items():
        assert value <= report["upper_bound_sum"], name
    assert report["sum"] <= report["upper_bound_sum"] + 1e-6
    assert report["sum"] > max(others.values())


def test_coordination_lowers_the_grid_penalty(env: FleetEnv) -> None:
    """Rounds of coordinate ascent trade the grid-free schedule's concurrent charging for a spread one."""
    _first_test_day(env)
    problem = env.day_problem()
    alone, coordinated = plan_day(problem, env.config, sweeps=0), plan_day(problem, env.config, sweeps=2)
    charging = lambda r: (r > 0).sum(axis=1)  # noqa: E731  EVs charging in each slot
    assert charging(coordinated.rates).max() < charging(alone.rates).max()


def test_a_continuous_test_plans_each_day_from_where_the_plan_left_the_fleet() -> None:
    """test_protocol 'continuous': day k's plan starts from the SoC day k - 1's plan ended with, and the
    schedule beats the references over the days it carries."""
    env = FleetEnv(world_config("paper", fleet={"num_evs": 6}), InProcessGridLink())
    assert env.config.test_protocol == "continuous"
    policy = ClairvoyantPolicy(env, sweeps=2)
    starts, ends = [], []
    for k in range(DAYS):
        obs = env.reset(seed=10_000 + k, options={"scenario": OneDay("test", date=env.split.test[k]), "carry": k > 0})
        starts.append(env.day_problem().soc0.copy())
        for _ in range(env.n_slots):
            obs, *_ = env.step(policy.act(obs)[:, 0])
        ends.append(env.carry_state().soc.copy())
    np.testing.assert_array_equal(starts[1], ends[0])
    report = reference_report(env, DAYS, sweeps=2)
    for name, r in reference_reports(env, DAYS, 0, ("random", "always-max")).items():
        assert report["sum"] > r.sum, name
    assert report["sum"] <= report["upper_bound_sum"] + 1e-6


def test_refuses_what_it_does_not_model() -> None:
    slot_end = FleetEnv(world_config("table-i", fleet={"num_evs": 2}, reward={"anxiety_judged": "slot-end"}),
                        InProcessGridLink())
    slot_end.reset(seed=1)
    with pytest.raises(ValueError, match="slot start"):
        slot_end.day_problem()


def test_a_best_response_gains_against_a_fleet_that_always_charges(env: FleetEnv) -> None:
    """Each EV's best response to the others' recorded powers earns it more than its recorded day."""
    from fedv2g.clairvoyant import unilateral_gains

    gains = unilateral_gains(env, ConstantPolicy(1.0), days=1)
    assert gains["own_gain_per_day"] > 1.0
    assert gains["policy_sum_per_day"] == pytest.approx(evaluate(env, ConstantPolicy(1.0), 1).sum)
