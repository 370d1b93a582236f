"""Flower ClientApp: one EV. Trains its agent (N = 1 of the batched code) against the grid service.

Each round, the EV loads its local state from disk (replay buffer, optimizers, temperature and
RNG states, one file per round in `state-dir`/ev-K/; Flower starts a fresh ClientApp process per
message), takes the global actor and critics from the server's message (fedsac), runs the round's
episodes (client.rounds: the whole round again from that state if the grid goes away), and replies
with its actor and critics, its per-episode rewards and idle slots, and its replay buffer's size. Its driving data
never leaves it: the grid sees its power, the server its weights.

Node config (per SuperNode): `partition-id` (the EV's index in the fleet), `num-partitions`
(the fleet size), optional `grid-address` and `grid-token` (this EV's credential only), and for
TLS to the grid `grid-root-cert`, with `grid-client-cert` and `grid-client-key` for mTLS (paths).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
from flwr.app import Context, Message, MetricRecord, RecordDict
from flwr.clientapp import ClientApp

from client.agents.config import run_agent_config
from client.envs.remote_grid import RemoteGridLink
from client.rounds import train_round
from client.training import first_global_model
from common.files import numbered_files, replacing
from common.model_record import ARRAYS, CONFIG, METRICS, from_records, layout_key, to_records
from common.run_spec import RunSpec

app = ClientApp()


def ev_of_node(node_config: Mapping[str, object], num_evs: int) -> tuple[int, int]:
    """(EV index, fleet size) from the SuperNode's node config; ValueError naming the bad key."""
    if "partition-id" not in node_config:
        raise ValueError("node config has no partition-id: start the SuperNode with "
                         "--node-config 'partition-id=K num-partitions=N'")
    try:
        k = int(str(node_config["partition-id"]))
        n = int(str(node_config.get("num-partitions", num_evs)))
    except ValueError:
        raise ValueError(f"node config partition-id={node_config['partition-id']!r} / num-partitions="
                         f"{node_config.get('num-partitions')!r} must be whole numbers") from None
    if n != num_evs:
        raise ValueError(f"node num-partitions {n} differs from the run's num-evs {num_evs}")
    if not 0 <= k < n:
        raise ValueError(f"node config partition-id {k} outside the fleet's EVs 0..{n - 1}")
    return k, n


@app.train()
def train(msg: Message, context: Context) -> Message:
    cfg = RunSpec.from_flower(context.run_config)
    k, _ = ev_of_node(context.node_config, cfg.num_evs)
    torch.set_num_threads(1)  # one EV per process: many processes share the machine's cores
    conf = msg.content.config_records[CONFIG]
    rnd, first, episodes = int(conf["round"]), int(conf["first-episode"]), int(conf["episodes"])
    state_dir = Path(cfg.state_dir) / f"ev-{k}"
    previous = state_before(state_dir, rnd)
    global_arrays = None
    if ARRAYS in msg.content.array_records:  # the federated algorithms' global model
        global_arrays = from_records(msg.content.array_records[ARRAYS], msg.content.config_records[layout_key(ARRAYS)])
    address = str(context.node_config.get("grid-address", cfg.grid_address))
    token = str(context.node_config.get("grid-token", ""))
    root_cert, client_cert = grid_tls(context.node_config)

    def open_link() -> RemoteGridLink:
        # The grid assigns this EV its stations at Join (the EV never reads the network's case).
        return RemoteGridLink(address, f"ev-{k}", None, token, root_certificates=root_cert,
                              client_cert=client_cert, episode_wire=cfg.episode_wire)

    done = train_round(cfg, k, first, episodes, previous, global_arrays, open_link)
    agent = done.agent
    carry = done.carry.to_arrays() if done.carry is not None else None
    save_state(state_dir, rnd, {**agent.state_dict(), "fleet_carry": carry}, previous)
    packed, layout = to_records(agent.federated_arrays())  # one object on the wire (common.model_record)
    content = RecordDict({
        ARRAYS: packed, layout_key(ARRAYS): layout,
        METRICS: MetricRecord({"ev": k, "episodes": episodes, "sum": done.sum, "power": done.power,
                                 "anxiety": done.anxiety, "grid": done.grid, "mean-sum": float(np.mean(done.sum)),
                                 "tries": done.tries, "updates": agent.n_updates, "idle": done.idle,
                                 "replay": len(agent.replay)}),
    })
    return Message(content=content, reply_to=msg)


@app.query()
def query(msg: Message, context: Context) -> Message:
    """The fleet's first global model (Algorithm 2, line 1; client.training.first_global_model), for a
    server strategy that must know what every EV starts round 0 from (server.nodes.first_model)."""
    cfg = RunSpec.from_flower(context.run_config)
    packed, layout = to_records(first_global_model(run_agent_config(cfg), cfg.seed))
    return Message(content=RecordDict({"first-model": packed, "first-model-layout": layout}), reply_to=msg)


def grid_tls(node_config: Mapping[str, object]) -> tuple[bytes | None, tuple[bytes, bytes] | None]:
    """TLS to the grid from the node config: `grid-root-cert` (PEM file of the CA that signed the
    grid's certificate; without it the channel is plaintext), and for mTLS `grid-client-cert` with
    `grid-client-key` (this EV's certificate and key). Returns (root PEM, (key PEM, cert PEM))."""

    def read(key: str) -> bytes | None:
        value = str(node_config.get(key, "") or "")
        if not value:
            return None
        try:
            return Path(value).read_bytes()
        except OSError as exc:
            raise ValueError(f"node config {key}={value!r}: cannot read it ({exc.strerror})") from None

    root, cert, key = read("grid-root-cert"), read("grid-client-cert"), read("grid-client-key")
    if (cert is None) != (key is None):
        raise ValueError("node config: grid-client-cert and grid-client-key go together (mTLS needs both)")
    if cert is not None and root is None:
        raise ValueError("node config: grid-client-cert needs grid-root-cert (mTLS runs over TLS)")
    return root, (key, cert) if key is not None and cert is not None else None


def state_before(state_dir: Path, rnd: int) -> Path | None:
    """The EV's state at the end of its latest round before `rnd` (None: it has not trained yet).

    One file per round, so that a round run again (a resumed run whose server stopped before it
    saved that round, after some EVs had finished it) starts from the state the first run started
    from, and the resumed run ends where an uninterrupted one does.
    """
    done = [(r, p) for r, p in _round_files(state_dir) if r < rnd]
    return max(done)[1] if done else None


def save_state(state_dir: Path, rnd: int, state: dict, loaded: Path | None) -> None:
    """Write round `rnd`'s end state, keeping the state this round started from (`loaded`, what a
    re-run of `rnd` loads again; not always round rnd - 1: an EV may have missed rounds); older ones go."""
    state_dir.mkdir(parents=True, exist_ok=True)
    path = state_dir / f"round-{rnd:03d}.pt"
    with replacing(path) as f:  # a killed client never leaves half a state file
        torch.save(state, f)
    for r, old in _round_files(state_dir):
        if r < rnd and old != loaded:
            old.unlink()


def _round_files(state_dir: Path) -> list[tuple[int, Path]]:
    return numbered_files(state_dir, "round-*.pt")
