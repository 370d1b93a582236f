"""common.task, a run's assembly: every process of a run builds its part from the one run config."""

from __future__ import annotations

import pytest

from client.agents import parse_agent_config
from client.envs.fleet_env import FleetEnv
from client.envs.grid_link import InProcessGridLink
from client.training import LoopConfig
from common import task
from common.algorithms import ALGOS, algorithm
from common.run_spec import RunSpec
from grid.clock import GridClock
from grid.physics.network import load_case
from grid.service_config import GridServiceConfig


@pytest.mark.parametrize("algo", ALGOS)
def test_every_algorithm_gets_its_agent_with_the_world_s_shapes(algo: str) -> None:
    run = RunSpec(algo=algo, batch_size=64, init_alpha=0.05, world="paper")
    agent = parse_agent_config(task.agent_settings(run))
    assert agent.algo == algorithm(algo).agent and agent.batch_size == 64
    assert (agent.obs_dim, agent.act_dim, agent.action_low, agent.action_high) == (53, 1, -0.2, 1.0)
    assert getattr(agent, "init_alpha", 0.05) == 0.05  # SAC's temperature; DDPG and TD3 have none
    loop = LoopConfig(**task.loop_settings(run))
    assert (loop.gradient_steps, loop.learning_starts) == (run.gradient_steps, run.learning_starts)


def test_the_grid_and_the_evs_agree_on_the_fleet_of_a_run() -> None:
    """A run's fleet seed reaches both sides: the stations the grid assigns at Join are where each
    EV's own world puts it (what client.rounds.check_same_stations checks in a real run)."""
    run = RunSpec(num_evs=6, fleet_seed=5, seed=2, world="alternative")
    world = run.world_config()
    assert (world.fleet.num_evs, world.fleet.fleet_seed, world.preset) == (6, 5, "alternative")
    grid_cfg = GridServiceConfig(**task.grid_settings(run))
    assert (grid_cfg.num_evs, grid_cfg.seed, grid_cfg.fleet_seed) == (6, 2, 5)
    grid = GridClock(load_case(world.fleet.case), grid_cfg, None)
    env = FleetEnv(world, InProcessGridLink(world.fleet.case))
    evs = [[int(env.station_bus_ids[env.home[k]]), int(env.station_bus_ids[env.office[k]])] for k in range(6)]
    assert [grid.fleet_buses(f"ev-{k}") for k in range(6)] == evs
    other = GridClock(load_case(world.fleet.case), GridServiceConfig(**task.grid_settings(
        run.model_copy(update={"fleet_seed": 0}))), None)
    assert [other.fleet_buses(f"ev-{k}") for k in range(6)] != evs  # the seed matters, so the test can fail


def test_the_run_config_text_round_trips() -> None:
    run = RunSpec(num_evs=4, out_dir="runs/with space", episode_batching=True, init_alpha=0.25)
    assert RunSpec.from_text(run.to_text()) == run
    with pytest.raises(ValueError, match="not a key=value pair"):
        RunSpec.from_text("num-evs=3 stray")


def test_every_run_setting_of_an_agent_field_reaches_the_agents_and_the_loop() -> None:
    """A RunSpec field named as a field of the agent's config or of the training loop's is what the agent or
    the loop gets, in every form of run (they all assemble through common.task)."""
    from spec_helpers import other_value

    from client.agents import DDPGConfig, SACConfig

    for cls in (SACConfig, DDPGConfig):
        shared = sorted(set(RunSpec.model_fields) & set(cls.model_fields) - {"algo"})  # algo: the agent's tag
        assert {"batch_size", "gamma", "idle_band"} <= set(shared)
        for name in shared:
            run = RunSpec(algo="fedsac" if cls is SACConfig else "ddpg-marl", **{name: other_value(name)})
            assert getattr(parse_agent_config(task.agent_settings(run)), name) == getattr(run, name), name
    assert set(LoopConfig.model_fields) <= set(RunSpec.model_fields)  # each loop setting is a run setting by name
    for name in LoopConfig.model_fields:
        run = RunSpec(**{name: other_value(name)})
        assert getattr(LoopConfig(**task.loop_settings(run)), name) == getattr(run, name), name
