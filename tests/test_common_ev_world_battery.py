"""Hand-checked values of the EV equations (5)-(8), (10)-(14), (16), (17) in common.ev_world.battery."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.ev_world import battery as em

C, ETA = 0.03, 0.98


def test_eq6_power_charging_and_discharging():
    p = em.ev_power_mw(np.array([0.5, 1.0, 0.0, -0.2]), C, ETA, ETA)
    # 0.5 * 0.03 / 0.98 ; 0.03 / 0.98 ; 0 ; 0.98 * (-0.2) * 0.03 (grid receives 5.88 kW)
    np.testing.assert_allclose(p, [0.015306122448979591, 0.030612244897959183, 0.0, -0.00588], rtol=1e-15)


def test_eq8_limits_follow_from_rate_limits():
    lo, hi = em.power_limits_mw(-0.2, 1.0, C, ETA, ETA)
    assert lo == pytest.approx(-0.00588) and hi == pytest.approx(0.030612244897959183)
    em.check_power_limits(np.array([lo, hi, 0.0]), lo, hi)
    with pytest.raises(ValueError, match=r"EV power\[1\] = 0.04 MW is outside eq. \(8\)"):
        em.check_power_limits(np.array([0.0, 0.04]), lo, hi)


def test_eq7_aggregator_sums_evs_per_station():
    p = np.array([0.01, 0.02, -0.005, 0.03])
    agg = em.aggregator_power_mw(np.array([2, 0, 2, 1]), p, 3)
    np.testing.assert_allclose(agg, [0.02, 0.03, 0.005])
    # leading scenario axis
    agg2 = em.aggregator_power_mw(np.array([0, 0]), np.array([[1.0, 2.0], [3.0, -1.0]]), 1)
    np.testing.assert_allclose(agg2, [[3.0], [2.0]])


def test_eq5_soc_moves_only_while_plugged_and_cut_keeps_bounds():
    soc = np.array([0.5, 0.5, 0.95, 0.1])
    a = em.cut_rate_to_soc_bounds(soc, np.array([0.3, 0.3, 0.2, -0.2]))
    np.testing.assert_allclose(a, [0.3, 0.3, 0.05, -0.1])  # 0.95 + 0.05 = 1 ; 0.1 - 0.1 = 0
    nxt = em.soc_transition(soc, a, np.array([True, False, True, True]))
    np.testing.assert_allclose(nxt, [0.8, 0.5, 1.0, 0.0])


@pytest.mark.parametrize(
    ("t", "t_a", "t_d", "b1", "b2", "want"),
    [
        (5, 0, 10, 0.9, 9.0, 0.9 * (math.exp(-4.5) - 1) / (math.exp(-9) - 1)),  # 0.8901117516324663
        (2, 0, 4, 0.85, 6.0, 0.85 * (math.exp(-3) - 1) / (math.exp(-6) - 1)),  # 0.8096880077990681
        (10, 10, 14, 0.9, 9.0, 0.0),  # at arrival
        (14, 10, 14, 0.9, 9.0, 0.9),  # at departure: SoC^d
    ],
)
def test_eq10_expected_soc_points(t, t_a, t_d, b1, b2, want):
    got = float(em.expected_soc(t, t_a, t_d, b1, b2))
    assert got == pytest.approx(want, abs=1e-15)


def test_eq10_literal_values():
    np.testing.assert_allclose(em.expected_soc(np.array([5, 2]), np.array([0, 0]), np.array([10, 4]),
                                              np.array([0.9, 0.85]), np.array([9.0, 6.0])),
                               [0.8901117516324663, 0.8096880077990681], rtol=1e-14)


def test_eq11_power_reward():
    r = em.power_reward(np.array([0.6, 0.6, 0.6]), np.array([0.5, -0.2, 0.5]), np.array([True, True, False]))
    np.testing.assert_allclose(r, [-0.3, 0.12, 0.0])


def test_eq12_time_anxiety():
    t = np.array([5, 5, 2, 10])
    r = em.time_anxiety_reward(t, t_x=np.array([3, 3, 3, 3]), t_d=np.array([10, 10, 10, 10]),
                              soc_x=np.array([0.8, 0.4, 0.8, 0.8]), soc=np.array([0.5, 0.5, 0.5, 0.5]))
    np.testing.assert_allclose(r, [-0.09, 0.0, 0.0, 0.0])  # before t_x and at t_d: 0


def test_eq13_range_anxiety_only_at_departure():
    r = em.range_anxiety_reward(np.array([10, 9, 10]), np.array([10, 10, 10]), np.array([0.9, 0.9, 0.9]),
                               np.array([0.6, 0.6, 0.95]))
    np.testing.assert_allclose(r, [-0.09, 0.0, 0.0])


def test_eq14_anxiety_combination():
    assert float(em.anxiety_reward(-0.09, -0.04, 36.0, 16.0)) == pytest.approx(-3.88)


def test_eq16_grid_reward_sign_cases():
    g = np.array([0.5, 0.5, -0.2, 0.5, 0.01])
    g_i = np.array([0.03, -0.005, -0.005, 0.0, 0.03])
    a = np.array([0.5, -0.1, -0.1, 0.0, 0.5])
    np.testing.assert_allclose(em.grid_reward(g, g_i, a), [-0.47, 0.0, -0.195, 0.0, 0.0])


def test_eq17_sum():
    assert float(em.sum_reward(-0.35, -3.88, -0.47, 9.0, 1.0, 100.0)) == pytest.approx(-54.03)


def test_bad_actions_nan_inf_raise_and_out_of_range_clip_or_raise():
    with pytest.raises(ValueError, match=r"action\[1\] = nan is not finite"):
        em.validate_actions([0.1, float("nan")], -0.2, 1.0)
    with pytest.raises(ValueError, match=r"action\[0\] = inf is not finite"):
        em.validate_actions([float("inf")], -0.2, 1.0)
    np.testing.assert_array_equal(em.validate_actions([1.5, -0.7, 0.3], -0.2, 1.0), [1.0, -0.2, 0.3])
    with pytest.raises(ValueError, match=r"action\[0\] = 1.5 is outside the allowed range \[-0.2, 1.0\]"):
        em.validate_actions([1.5], -0.2, 1.0, policy="error")
