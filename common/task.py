"""A run's assembly: what each process of a distributed run builds from the run config.

The role of `task.py` in Flower's app template. The local engine, the ClientApp, the ServerApp, the
grid service (`fedv2g grid serve --run-config`), the launcher, the compose generator and the
distributed bench all start from one `RunSpec` (common.run_spec) and take their pieces from here,
so a run setting is read in one place:

* `RunSpec.world_config`: the EVs' world (preset and readings, fleet size, prices);
* `agent_settings`: the fields of the algorithm's agent config (client.agents parses them), its
  shapes and action bounds from the world's spaces;
* `loop_settings`: the fields of the training loop's config (client.training.LoopConfig);
* `grid_settings`: the fields of the grid service's config (grid.service_config.GridServiceConfig) that
  the run and its world decide: fleet size, clock seed, deadlines, eq. (8)'s power limits, stations;
* `RunSpec.to_text` / `from_text` (common.run_spec): the run config on a command line.

Plain data out, so that this floor imports neither the learning code nor the grid.
"""

from __future__ import annotations

from typing import Any

from common.algorithms import algorithm
from common.ev_world.battery import power_limits_mw
from common.ev_world.config import EVWorldConfig
from common.ev_world.spaces import space_fields, world_spaces
from common.run_spec import RunSpec


def agent_settings(run: RunSpec) -> dict[str, Any]:
    """The agent config of every EV of the run, as a mapping for client.agents.parse_agent_config: the
    algorithm's agent with the run's batch and (SAC only) temperature, its shapes from the world's spaces."""
    agent = algorithm(run.algo).agent
    fields: dict[str, Any] = {"algo": agent, "batch_size": run.batch_size, "gamma": run.gamma,
                              "idle_band": run.idle_band, "critic_layer_norm": run.critic_layer_norm,
                              "actor_lr": run.actor_lr, "critic_lr": run.critic_lr, "tau": run.tau,
                              **space_fields(*world_spaces(run.world_config()))}
    if run.deadline_guard:  # where the guard reads the state
        world = run.world_config()
        fields.update(deadline_guard=True, history_hours=world.prices.history_hours,
                      slot_hours=world.battery.slot_hours)
    if agent in ("sac", "sac-discrete"):  # DDPG and TD3 have no temperature
        fields["init_alpha"] = run.init_alpha
    if agent == "sac-discrete":
        fields.update(levels=run.levels(), target_entropy_scale=run.target_entropy_scale, ev_phase=run.ev_phase)
    return fields


def loop_settings(run: RunSpec) -> dict[str, Any]:
    """The training loop's settings (client.training.LoopConfig fields)."""
    return {"gradient_steps": run.gradient_steps, "learning_starts": run.learning_starts,
            "reward_scale": run.reward_scale, "n_step": run.n_step, "day_end": run.day_end,
            "warmup_policy": run.warmup_policy}


def grid_settings(run: RunSpec) -> dict[str, Any]:
    """The grid service's settings that the run decides (grid.service_config.GridServiceConfig fields): the
    fleet, the clock's seed, deadlines and episodes, and what the EVs' world decides (`world_grid_settings`)."""
    return {"num_evs": run.num_evs, "seed": run.seed, "slot_deadline_s": run.slot_deadline_s,
            "first_slot_deadline_s": run.first_slot_deadline_s,
            # the run's clock: no EV can move the grid to an episode the run does not have
            "run_episodes": run.num_server_rounds * run.episodes_per_round,
            "episodes_per_round": run.episodes_per_round, "resumed": run.resume,
            "wire": grid_wire(run),
            **world_grid_settings(run.world_config())}


def grid_wire(run: RunSpec) -> str:
    """How the run's EVs submit an episode to the grid: a batch per episode only where they plan it and send it
    whole (episode-batching with episode-wire 'batch'), else slot by slot."""
    return "batch" if run.episode_batching and run.episode_wire == "batch" else "slots"


def world_grid_settings(world: EVWorldConfig) -> dict[str, Any]:
    """The grid service's settings that the EVs' world decides: eq. (8)'s power limits (its battery)
    and the fleet seed that places each EV at its stations (its fleet)."""
    b = world.battery
    p_min, p_max = power_limits_mw(b.a_min, b.a_max, b.capacity_mwh, b.eta_c, b.eta_d)
    return {"ev_power_min_mw": p_min, "ev_power_max_mw": p_max, "fleet_seed": world.fleet.fleet_seed,
            "distinct_home_buses": world.fleet.distinct_home_buses}
