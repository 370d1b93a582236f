"""Options beyond the paper: the last g_t in the state, an idle band on the policy, day_end 'auto'."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from client.agents import make_agent
from client.agents.config import run_agent_config
from client.envs.fleet_env import FleetEnv
from client.envs.grid_link import InProcessGridLink
from client.training import LoopConfig, run_episode
from common.ev_world.config import world_config
from common.ev_world.spaces import ObservationLayout
from common.run_spec import RunSpec


def test_observe_grid_puts_the_last_broadcast_in_the_state():
    world = world_config("table-i", fleet={"num_evs": 3}, observe_grid=True)
    env = FleetEnv(world, InProcessGridLink())
    lay = env.layout
    obs = env.reset(seed=1)
    assert obs.shape == (3, world.prices.history_hours + 7) == (3, lay.dim) == (3, env.observation_space.shape[0])
    assert lay.grid == slice(lay.dim - 2, lay.dim)  # the two readings come last
    assert np.all(obs[:, lay.grid] == 0.0)  # nothing broadcast yet in this episode
    full_fleet_mw, one_ev_mw = 3 * env.p_limits_mw[1], env.p_limits_mw[1]
    obs, _, _, _, info = env.step(np.ones(3))
    np.testing.assert_allclose(obs[:, lay.g_fleet], info["g_mw"] / full_fleet_mw, rtol=1e-6)
    np.testing.assert_allclose(obs[:, lay.g_own], info["g_i_mw"] / one_ev_mw, rtol=1e-6)
    assert lay.soc == world.prices.history_hours + 2  # SoC stays where the paper's state has it
    np.testing.assert_allclose(obs[:, lay.soc], info["soc"], rtol=1e-6)
    assert info["g_mw"] > 0


def test_observe_grid_refuses_episode_batching():
    world = world_config(fleet={"num_evs": 2}, observe_grid=True)
    with pytest.raises(ValueError, match="episode batching"):
        FleetEnv(world, InProcessGridLink(), episode_batching=True)
    with pytest.raises(ValidationError, match="observe-grid"):
        RunSpec(observe_grid=True, episode_batching=True)


def test_the_idle_band_sends_zero_and_replay_keeps_the_policys_action():
    world = world_config("table-i", fleet={"num_evs": 2})
    cfg = RunSpec(algo="sac-marl", world="table-i", num_evs=2, idle_band=0.05, batch_size=16)
    assert cfg.world_config() == world
    agent = make_agent(run_agent_config(cfg), [0, 1], seed=0)
    np.testing.assert_array_equal(agent.request(np.array([[0.04], [-0.049], [0.05], [-0.2]], dtype=np.float32),
                                                np.zeros((4, 53), np.float32)),
                                  np.array([[0.0], [0.0], [0.05], [-0.2]], dtype=np.float32))
    env = FleetEnv(world, InProcessGridLink())
    sent: list[np.ndarray] = []
    step = env.step
    env.step = lambda a: (sent.append(np.asarray(a).copy()), step(a))[1]  # record what the EVs request
    loop = LoopConfig(learning_starts=1, gradient_steps=0)
    run_episode(env, agent, 0, 0, grid_reward=True, learn=True, loop=loop)  # warm-up: uniform random actions
    stored = agent.replay.state_dict()
    actions = stored["actions"].numpy()[:, :24, 0].T  # (24 slots, 2 EVs): what the policy chose
    requested = np.array(sent)
    band = np.abs(actions) < 0.05
    assert band.any() and (~band).any()
    np.testing.assert_array_equal(requested[band], 0.0)
    np.testing.assert_allclose(requested[~band], actions[~band])


@pytest.mark.parametrize(("protocol", "ends"), [("independent-days", True), ("continuous", False)])
def test_day_end_auto_follows_the_training_protocol(protocol, ends):
    assert LoopConfig().ends_day(protocol) is ends
    assert LoopConfig(day_end="terminate").ends_day(protocol) and not LoopConfig(day_end="truncate").ends_day(protocol)


def test_the_deadline_guard_requests_the_maximum_where_the_ev_cannot_wait():
    """In the slot before its anxiety onset an EV at SoC 0.2 of SoC^d 0.9 must charge now (need = SoC^d: no slot is
    left after this one), one at SoC 0.95 may wait: the guard overrides the first EV's idle choice, not the second's."""
    cfg = RunSpec(algo="sac-marl-discrete", num_evs=2, deadline_guard=True)
    agent = make_agent(run_agent_config(cfg), [0, 1], seed=0)
    at = ObservationLayout(cfg.world_config().prices.history_hours)
    obs = np.zeros((2, at.dim), np.float32)
    obs[:, at.onset], obs[:, at.soc_d], obs[:, at.soc] = 1 / 24, 0.9, (0.2, 0.95)
    np.testing.assert_array_equal(agent.request(np.zeros((2, 1), np.float32), obs), [[1.0], [0.0]])
    unguarded = make_agent(run_agent_config(cfg.model_copy(update={"deadline_guard": False})), [0, 1], seed=0)
    np.testing.assert_array_equal(unguarded.request(np.zeros((2, 1), np.float32), obs), [[0.0], [0.0]])
