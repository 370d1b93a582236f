"""Flower ClientApp: one EV. Trains its agent (N = 1 of the batched code) against the grid service.

Each round, the EV loads its local state from disk (replay buffer, optimizers, temperature and
RNG states; Flower starts a fresh ClientApp process per message), takes the global actor and
critics from the server's message (fedsac), runs the round's episodes, and replies with its
actor and critics and its per-episode rewards. Its driving data never leaves it: the grid sees
its power, the server its weights.

Node config (per SuperNode): `partition-id` (the EV's index in the fleet), `num-partitions`
(the fleet size), optional `grid-address` and `grid-token` (this EV's credential only).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from flwr.app import ArrayRecord, Context, Message, MetricRecord, RecordDict
from flwr.clientapp import ClientApp

from client.agents import make_agent, parse_agent_config
from client.envs.fleet_env import FleetEnv
from client.envs.remote_grid import RemoteGridLink
from client.training import LoopConfig, algo_spec, run_episode
from common.drivers import assign_buses
from common.ev_config import EVWorldConfig
from common.run_config import FlowerRunConfig

app = ClientApp()


def world_for(cfg: FlowerRunConfig, base: EVWorldConfig | None = None) -> EVWorldConfig:
    """The EV world of a run: the fleet size comes from the run (one SuperNode per EV)."""
    base = base or EVWorldConfig()
    world = base.with_prices(**cfg.price_overrides())
    return world.model_copy(update={"fleet": base.fleet.model_copy(update={"n_evs": cfg.num_evs})})


def ev_buses(world: EVWorldConfig, k: int) -> list[int]:
    """EV k's home and office station buses, as the fleet env assigns them."""
    from grid.network import load_case

    stations = load_case(world.fleet.case).station_bus_ids
    home, office = assign_buses(stations, world.fleet)
    return [int(stations[home[k]]), int(stations[office[k]])]


def agent_for(cfg: FlowerRunConfig, k: int):
    spec = algo_spec(cfg.algo)
    fields: dict[str, object] = {"algo": spec.agent.model_fields["algo"].default, "batch_size": cfg.batch_size}
    if "init_alpha" in spec.agent.model_fields:  # SAC; DDPG and TD3 have no temperature
        fields["init_alpha"] = cfg.init_alpha
    agent_cfg = parse_agent_config(fields)
    return make_agent(agent_cfg, [k], cfg.seed)


@app.train()
def train(msg: Message, context: Context) -> Message:
    cfg = FlowerRunConfig.from_flower(context.run_config)
    k = int(context.node_config["partition-id"])
    n = int(context.node_config.get("num-partitions", cfg.num_evs))
    if n != cfg.num_evs:
        raise ValueError(f"node num-partitions {n} differs from the run's num-evs {cfg.num_evs}")
    torch.set_num_threads(1)  # one EV per process: many processes share the machine's cores
    world = world_for(cfg)
    spec = algo_spec(cfg.algo)
    agent = agent_for(cfg, k)
    state_path = Path(cfg.state_dir) / f"ev-{k}.pt"
    first_round = not state_path.exists()
    if not first_round:
        agent.load_state_dict(torch.load(state_path, map_location="cpu", weights_only=False))
    if "global" in msg.content.array_records:
        arrays = {name: a.numpy() for name, a in msg.content.array_records["global"].items()}
        # The first global model replaces the EV's own initial weights, target critics included.
        agent.set_federated_arrays(arrays, sync_targets=first_round)
    conf = msg.content.config_records["config"]
    first, episodes = int(conf["first-episode"]), int(conf["episodes"])
    address = str(context.node_config.get("grid-address", cfg.grid_address))
    token = str(context.node_config.get("grid-token", ""))
    loop = LoopConfig(gradient_steps_per_episode=cfg.gradient_steps, learning_starts=cfg.learning_starts)
    sums, grid_r, power, anxiety = [], [], [], []
    with RemoteGridLink(address, f"ev-{k}", ev_buses(world, k), token, episode_wire=cfg.episode_wire) as link:
        env = FleetEnv(world, grid=link, ev_indices=[k], episode_batching=cfg.episode_batching)
        for e in range(first, first + episodes):
            m = run_episode(env, agent, cfg.seed, e, grid_reward=spec.grid_reward, learn=True, loop=loop)
            check_same_prices(env, link.episode_prices)
            sums.append(m.sum)
            power.append(m.power)
            anxiety.append(m.anxiety)
            grid_r.append(m.grid)
    state_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = state_path.with_suffix(".tmp")
    torch.save(agent.state_dict(), tmp)
    tmp.replace(state_path)  # a killed client never leaves half a state file
    content = RecordDict({
        "arrays": ArrayRecord({name: _array(a) for name, a in agent.federated_arrays().items()}),
        "metrics": MetricRecord({"ev": k, "episodes": episodes, "sum": sums, "power": power,
                                 "anxiety": anxiety, "grid": grid_r, "mean-sum": float(np.mean(sums))}),
    })
    return Message(content=content, reply_to=msg)


def check_same_prices(env: FleetEnv, grid_prices: np.ndarray | None) -> None:
    """The EV's environment must run on the prices the grid broadcasts (same files, same day)."""
    start = env.prices.day_index(env.start_date) * 24
    mine = env.prices.flat()[start : start + env.n_slots]
    if grid_prices is None or grid_prices.shape != mine.shape or not np.allclose(mine, grid_prices, atol=1e-9):
        raise ValueError(f"EV prices ({env.price_source}, {env.prices.report.source}) differ from the grid's for "
                         f"{env.start_date}: give the grid and every EV the same price-source and price-dir")


def _array(a: np.ndarray):
    from flwr.app import Array

    return Array(np.ascontiguousarray(a))

