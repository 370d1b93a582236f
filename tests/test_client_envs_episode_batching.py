"""Episode batching: an EV's actions within an episode do not depend on g_t, so the grid can solve
an episode's slots in one batch; the rewards are those of slot-by-slot stepping."""

from __future__ import annotations

import numpy as np
import pytest

from client.agents import SACConfig, make_agent
from client.envs.fleet_env import FleetEnv
from client.envs.grid_link import InProcessGridLink
from client.training import LoopConfig, run_episode
from common.ev_world.config import EVWorldConfig


def _world(n: int) -> EVWorldConfig:
    base = EVWorldConfig()
    return base.model_copy(update={"fleet": base.fleet.model_copy(update={"num_evs": n})})


@pytest.mark.parametrize("learn", [False, True])
def test_batched_episode_equals_per_slot(learn):
    world = _world(6)
    loop = LoopConfig(learning_starts=24, gradient_steps=2)
    out = {}
    for batching in (False, True):
        env = FleetEnv(world, InProcessGridLink(world.fleet.case), episode_batching=batching)
        agent = make_agent(SACConfig(batch_size=16), 6, seed=1)
        out[batching] = [run_episode(env, agent, 5, e, grid_reward=True, learn=learn, loop=loop) for e in range(3)]
    for a, b in zip(out[False], out[True], strict=True):
        assert a.date == b.date
        np.testing.assert_allclose(b.per_ev_sum, a.per_ev_sum, rtol=0, atol=1e-9)
        assert b.grid == pytest.approx(a.grid, abs=1e-9) and b.g_std_mw == pytest.approx(a.g_std_mw, abs=1e-12)
        assert b.power == a.power and b.anxiety == a.anxiety
    assert any(m.grid != 0 for m in out[False])


def test_settle_before_the_end_is_refused():
    env = FleetEnv(_world(2), InProcessGridLink(), episode_batching=True)
    env.reset(seed=0)
    env.step(np.array([0.5, 0.5]))
    with pytest.raises(RuntimeError, match="after the episode's last slot"):
        env.settle_grid()
