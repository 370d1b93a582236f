"""The readings of the paper as world config: presets, anxiety onset and timing, carried days, bad names."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from client.envs import FleetEnv, InProcessGridLink, OneDay
from client.evaluation import ConstantPolicy, evaluate
from common.ev_world import battery as em
from common.ev_world.config import WORLD_PRESETS, EVWorldConfig, world_config
from common.run_profiles import build_spec

SYNTH = {"source": "synthetic"}


@pytest.fixture(scope="module")
def grid():
    return InProcessGridLink("case74ds")


def test_default_world_is_the_paper_preset_and_presets_differ_where_they_say():
    assert EVWorldConfig() == world_config("paper") and EVWorldConfig().preset == "paper"
    paper, table_i, alt = (world_config(n) for n in ("paper", "table-i", "alternative"))
    assert paper.test_protocol == paper.train_protocol == "continuous"
    assert table_i.test_protocol == table_i.train_protocol == "independent-days"
    same = {"preset", "test_protocol", "train_protocol"}
    assert paper.model_dump(exclude=same) == table_i.model_dump(exclude=same)
    assert (alt.drivers.anxiety_onset, alt.battery.min_rate, alt.reward.anxiety_judged, alt.prices.centre,
            alt.prices.test_days, alt.test_protocol, alt.train_protocol) == (
        "stay", 0.05, "slot-end", "none", "random", "independent-days", "independent-days")
    # a field beside the preset overrides that reading alone, and a dumped world reads back the same
    one = world_config("alternative", battery={"min_rate": 0.0})
    assert one.battery.min_rate == 0.0 and one.prices.centre == "none"
    assert EVWorldConfig.model_validate(one.model_dump()) == one
    assert set(WORLD_PRESETS) == {"table-i", "paper", "alternative"}


def test_unknown_preset_or_reading_is_a_clear_error():
    with pytest.raises(ValidationError, match="unknown world preset 'papr'; choose one of table-i, paper, alternative"):
        world_config("papr")
    with pytest.raises(ValidationError, match=r"prices\.centre\n.*'none', 'window-mean', 'daily-mean' or 'rolling-24h"):
        world_config("paper", prices={"centre": "median"})
    with pytest.raises(ValidationError, match=r"drivers\.anxiety_onset"):
        world_config("paper", drivers={"anxiety_onset": "sometimes"})
    with pytest.raises(ValidationError, match=r"test_protocol"):
        EVWorldConfig(test_protocol="weekly")
    # the run config takes a preset by name
    assert build_spec("quick", {"world": "paper"}).world_config() == world_config("paper")
    with pytest.raises(ValueError, match="unknown world preset 'nope'"):
        build_spec("quick", {"world": "nope"})


@pytest.mark.parametrize("onset", ["window", "stay"])
def test_anxiety_onset_readings(grid, onset):
    env = FleetEnv(world_config("table-i", prices=SYNTH, drivers={"anxiety_onset": onset}), grid=grid)
    windows = []
    for seed in range(20):
        env.reset(seed=seed)
        s = env.sessions
        assert np.all((s.t_a <= s.t_x) & (s.t_x < s.t_d))
        windows.append(s.t_d - s.t_x)
    w = np.concatenate(windows, axis=1)
    kind_ranges = {0: (1, 4), 1: (1, 2), 2: (2, 4)}
    for k, (_, hi) in kind_ranges.items():
        mine = w[env.kind == k]
        if onset == "window":  # t_x = max(t_a, t_d - d), d in the kind's range (a stay may be shorter)
            assert mine.min() >= 1 and mine.max() == hi
        else:  # uniform over the stay: over long home stays the window reaches far back
            assert mine.max() > 8


def _expected_anxiety(env: FleetEnv, soc_path: np.ndarray, judged: str) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. (12)-(13) per slot from the sessions, as the paper writes them (slot-start) or at slot end."""
    s, L = env.sessions, env.n_slots
    ta = np.zeros((L, env.n))
    ra = np.zeros((L, env.n))
    for i in range(env.n):
        for j in range(s.t_a.shape[1]):
            for t in range(L):
                tau, soc = (t, soc_path[t, i]) if judged == "slot-start" else (t + 1, soc_path[t + 1, i])
                if s.t_x[i, j] <= tau < s.t_d[i, j]:
                    sx = em.expected_soc(tau, s.t_a[i, j], s.t_d[i, j], s.beta1[i, j], s.beta2[i, j])
                    ta[t, i] += -max(float(sx) - soc, 0.0) ** 2
                if tau == s.t_d[i, j]:
                    ra[t, i] += -max(s.beta1[i, j] - soc, 0.0) ** 2
    return ta, ra


@pytest.mark.parametrize("judged", ["slot-start", "slot-end"])
def test_anxiety_judged_at_slot_start_or_end(grid, judged):
    env = FleetEnv(world_config("table-i", prices=SYNTH, reward={"anxiety_judged": judged},
                                fleet={"num_evs": 6}), grid=grid)
    env.reset(seed=3)
    soc = [env._soc.copy()]
    got_ta, got_ra = [], []
    rng = np.random.default_rng(0)
    for _ in range(env.n_slots):
        _, _, _, _, info = env.step(rng.uniform(-0.2, 0.15, env.n))
        soc.append(info["soc"])
        got_ta.append(info["r_time_anxiety"])
        got_ra.append(info["r_range_anxiety"])
    want_ta, want_ra = _expected_anxiety(env, np.array(soc), judged)
    np.testing.assert_allclose(np.array(got_ta), want_ta, atol=1e-6)
    np.testing.assert_allclose(np.array(got_ra), want_ra, atol=1e-12)
    assert (want_ra != 0).any() and (want_ta != 0).any()  # the day holds departures and anxious slots


def test_carried_day_continues_soc_and_the_overnight_session(grid):
    env = FleetEnv(world_config("paper", prices=SYNTH, fleet={"num_evs": 5}), grid=grid)
    env.reset(seed=1, options={"scenario": OneDay("test", date=env.split.test[0])})
    with pytest.raises(RuntimeError, match="continues one that has ended"):
        env.reset(seed=2, options={"carry": True})
    for _ in range(env.n_slots):
        _, _, _, _, info = env.step(np.full(env.n, -0.1))
    before, end_soc = env.sessions, info["soc"].copy()
    obs = env.reset(seed=2, options={"scenario": OneDay("test", date=env.split.test[1]), "carry": True})
    after = env.sessions
    np.testing.assert_allclose(obs[:, env.layout.soc], end_soc.astype(np.float32))
    for field in ("t_a", "t_d", "t_x"):
        np.testing.assert_array_equal(getattr(after, field)[:, 0], getattr(before, field)[:, -1] - 24)
    np.testing.assert_array_equal(after.beta1[:, 0], before.beta1[:, -1])
    assert np.all(after.t_a[:, 1] > after.t_d[:, 0])  # the day's trips follow the carried departure


def test_continuous_test_differs_from_independent_days_and_repeats(grid):
    policy = ConstantPolicy(0.3)
    cont = evaluate(FleetEnv(world_config("paper", prices=SYNTH), grid=grid), policy, days=5)
    indep = evaluate(FleetEnv(world_config("table-i", prices=SYNTH), grid=grid), policy, days=5)
    again = evaluate(FleetEnv(world_config("paper", prices=SYNTH), grid=grid), policy, days=5)
    assert cont.sum != indep.sum and cont.as_dict() == again.as_dict()
    assert cont.first_day == indep.first_day  # the same chronological test days
