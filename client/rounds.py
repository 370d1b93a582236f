"""One EV's training round against the grid service, replayed whole when the grid goes away.

A round is the unit that survives a dead grid: the EV's state at the round's start is on disk
(client.client_app.save_state keeps it), the grid's state is not. When the grid becomes unavailable
mid-round (killed, frozen past its deadline, unreachable: `GridUnavailableError`), the EV drops
everything the round did (the episodes already settled, the one in flight, their transitions and
gradient steps), waits for the grid with a growing backoff, and runs the round again from its start
state: the same weights, replay buffer and random-number states, so the round it completes is the
one an uninterrupted run completes, and no transition with a missing or doubled reward enters the
replay buffer. A restarted grid of the run opens at a round's first episode (the clock of grid.clock in
a resumed run), where every EV of the fleet starts again.

A refusal (`GridServiceError` with the grid's status) is not retried: asking again would get the
same answer.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from client.agents import make_agent
from client.agents.config import run_agent_config
from client.envs.fleet_env import FleetEnv
from client.envs.remote_grid import GridUnavailableError, RemoteGridLink
from client.training import LoopConfig, first_global_model, run_episode
from common import task
from common.algorithms import algorithm
from common.ev_world.drivers import Carry
from common.run_spec import RunSpec

log = logging.getLogger("fedv2g.client")

# Waits between tries after the grid went away: a restart takes a few seconds (the grid imports its
# solver and binds its port); 30 s at most between tries, and GRID_WAIT_S in all before giving up.
BACKOFF_S = (1.0, 2.0, 4.0, 8.0, 15.0, 30.0)
GRID_WAIT_S = 900.0


@dataclass
class RoundResult:
    """A completed round: the agent at its end and, per episode, eq. (17)'s reward and its parts."""

    agent: object
    sum: list[float] = field(default_factory=list)
    power: list[float] = field(default_factory=list)
    anxiety: list[float] = field(default_factory=list)
    grid: list[float] = field(default_factory=list)
    idle: list[int] = field(default_factory=list)  # per episode: slots the grid did not count for the EV
    tries: int = 1
    carry: Carry | None = None  # where the EV's continuous training simulation stands (train_protocol)


def agent_for(cfg: RunSpec, k: int):
    """EV k's fresh agent (its initial weights depend on the run seed and k alone)."""
    return make_agent(run_agent_config(cfg), [k], cfg.seed)


def round_start_agent(cfg: RunSpec, k: int, start_state: Mapping[str, Any] | None,
                      global_arrays: Mapping[str, np.ndarray] | None):
    """EV k's agent as the round starts: its state at the end of its previous round (the loaded round
    state file; None: a fresh agent), then the round's global model (fedsac), or in round 0 the fleet's first one."""
    agent = agent_for(cfg, k)
    first_round = start_state is None
    if start_state is not None:
        # A copy: the agent's optimizers may keep the given tensors, and a replayed try must find them unchanged.
        agent.load_state_dict(copy.deepcopy(start_state))
    if global_arrays is not None:
        # A global model that is the EV's first replaces its own initial weights, target critics included;
        # after that a personalised federation keeps the EV's own output layers.
        keep = agent.head_keys() if algorithm(cfg.algo).personal_heads and not first_round else frozenset()
        agent.set_federated_arrays(dict(global_arrays), sync_targets=first_round or cfg.sync_targets, keep=keep)
    elif algorithm(cfg.algo).federated and first_round:
        # Round 0: the server holds no model yet; every EV starts from the fleet's first global model.
        agent.set_federated_arrays(first_global_model(run_agent_config(cfg), cfg.seed), sync_targets=True)
    return agent


def train_round(cfg: RunSpec, k: int, first: int, episodes: int, start_state: Path | None,
                global_arrays: Mapping[str, np.ndarray] | None, open_link: Callable[[], RemoteGridLink],
                *, backoff_s: tuple[float, ...] = BACKOFF_S, grid_wait_s: float = GRID_WAIT_S) -> RoundResult:
    """Run episodes first..first+episodes-1 of EV k, learning; the whole round again from its start
    state whenever the grid becomes unavailable, for up to `grid_wait_s` of waiting in all.

    `open_link`: a new joined link to the grid (one per try). The EV's stations and each episode's
    prices are checked against the grid's (check_same_stations, check_same_prices): a ValueError.
    """
    world, algo, loop = cfg.world_config(), algorithm(cfg.algo), LoopConfig(**task.loop_settings(cfg))
    # The round state file is read once: every try starts from the same state (agent and carried simulation).
    saved = torch.load(start_state, map_location="cpu", weights_only=False) if start_state is not None else None
    carried = saved_carry(saved)
    waited, tries = 0.0, 0
    while True:
        tries += 1
        result = RoundResult(agent=round_start_agent(cfg, k, saved, global_arrays), tries=tries)
        try:
            with open_link() as link:
                env = FleetEnv(world, grid=link, ev_indices=[k], episode_batching=cfg.episode_batching)
                check_same_stations(env, link.bus_ids)
                if carried is not None:
                    env.restore_carry(carried)
                for e in range(first, first + episodes):
                    m = run_episode(env, result.agent, cfg.seed, e, grid_reward=algo.grid_reward, learn=True,
                                    loop=loop)
                    check_same_prices(env, link.episode_prices)
                    result.sum.append(m.sum)
                    result.power.append(m.power)
                    result.anxiety.append(m.anxiety)
                    result.grid.append(m.grid)
                    result.idle.append(m.idle)
                result.carry = env.carry_state() if env.can_carry else None
            return result
        except GridUnavailableError as exc:
            pause = backoff_s[min(tries - 1, len(backoff_s) - 1)]
            if waited + pause > grid_wait_s:
                raise GridUnavailableError(f"EV {k}: round from episode {first} given up after {tries} tries and "
                                           f"{waited:.0f} s waiting for the grid: {exc}") from None
            log.warning("EV %d: %s; the round runs again from episode %d in %.0f s (try %d)", k, exc, first,
                        pause, tries + 1)
            time.sleep(pause)
            waited += pause


def saved_carry(state: Mapping[str, Any] | None) -> Carry | None:
    """The continuous training simulation's state a loaded round state file holds (None: none)."""
    arrays = state.get("fleet_carry") if state is not None else None
    return Carry.from_arrays(arrays) if arrays is not None else None


def check_same_stations(env: FleetEnv, grid_buses: list[int]) -> None:
    """The EV's environment must charge where the grid admitted it (the same fleet seed on both sides)."""
    mine = [int(env.station_bus_ids[env.home[0]]), int(env.station_bus_ids[env.office[0]])]
    if mine != list(grid_buses):
        raise ValueError(f"EV {int(env.ev_indices[0])}: its world puts it at buses {mine}, the grid admitted it at "
                         f"{list(grid_buses)}: give the grid the EVs' fleet config (fedv2g grid serve --config)")


def check_same_prices(env: FleetEnv, grid_prices: np.ndarray | None) -> None:
    """The EV's environment must run on the prices the grid broadcasts (same files, same day)."""
    start = env.prices.day_index(env.start_date) * 24
    mine = env.prices.flat()[start : start + env.n_slots]
    if grid_prices is None or grid_prices.shape != mine.shape or not np.allclose(mine, grid_prices, atol=1e-9):
        raise ValueError(f"EV prices ({env.price_source}, {env.prices.report.source}) differ from the grid's for "
                         f"{env.start_date}: give the grid and every EV the same price-source and price-dir")
