"""The run's SuperNodes: waiting until every EV's node is there, and what most of them report.

In a deployment the EVs' SuperNodes connect over minutes; in Flower's Simulation Engine the whole
federation is registered at once, so a federation smaller than the fleet is an error at once.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from flwr.app import ConfigRecord, Message, RecordDict
from flwr.serverapp import Grid as FlowerGrid

from common.model_record import from_records
from server.checkpoints import arrays_sha256

log = logging.getLogger("fedv2g.server")

# What a user runs once so that Flower's Simulation Engine gives every EV a SuperNode of its own and
# runs all of them at once (one CPU each: the grid's slot barrier needs every EV stepping together).
SIMULATION_FEDERATION = ("--federation-config \"num-supernodes={n} client-resources-num-cpus=1 "
                         "init-args-num-cpus={n}\"")


class FederationTooSmallError(RuntimeError):
    """The Simulation Engine's federation has fewer SuperNodes than the run has EVs."""


def in_simulation(flower_grid: FlowerGrid) -> bool:
    """Whether this ServerApp runs in Flower's Simulation Engine (its in-process grid), where every
    SuperNode of the federation is registered at once, so the federation's size is known."""
    from flwr.superlink.grid.inmemory_grid import InMemoryGrid

    return isinstance(flower_grid, InMemoryGrid)


def wait_for_nodes(flower_grid: FlowerGrid, n: int, timeout_s: float, *, simulation: bool = False) -> list[int]:
    """The connected SuperNodes once `n` are there, or after `timeout_s` those that are (a deployment's
    EVs may still be starting). In the Simulation Engine a federation of fewer than `n` SuperNodes
    can never grow: FederationTooSmallError at once, naming the option that fixes it."""
    deadline = time.monotonic() + timeout_s
    last_said, seen = 0.0, -1
    while True:
        nodes = sorted(flower_grid.get_node_ids())
        if simulation and nodes and len(nodes) == seen and len(nodes) < n:
            raise FederationTooSmallError(
                f"the simulated federation has {len(nodes)} SuperNodes and the run has num-evs = {n}: one "
                f"SuperNode per EV is needed. Run it as `flwr run . {SIMULATION_FEDERATION.format(n=n)}`, or "
                f"set it once for the local SuperLink with `flwr federation simulation-config "
                f"--num-supernodes {n} --client-resources-num-cpus 1 --init-args-num-cpus {n}`")
        seen = len(nodes)
        if len(nodes) >= n or time.monotonic() > deadline:
            if len(nodes) < n:
                log.warning("only %d of %d SuperNodes connected after %.0f s; going on", len(nodes), n, timeout_s)
            return nodes
        if time.monotonic() - last_said > 30:
            log.info("waiting for SuperNodes: %d of %d connected (at most %.0f s more)", len(nodes), n,
                     deadline - time.monotonic())
            last_said = time.monotonic()
        time.sleep(0.5)


def first_model(flower_grid: FlowerGrid, nodes: list[int], timeout_s: float) -> dict[str, np.ndarray]:
    """The fleet's first global model (Algorithm 2, line 1) as most nodes report it: every honest EV
    builds the same one from the run seed (client.client_app.query), so one node cannot choose it."""
    ask = RecordDict({"config": ConfigRecord({"first-model": 1})})
    replies = flower_grid.send_and_receive([Message(content=ask, dst_node_id=n, message_type="query") for n in nodes],
                                    timeout=timeout_s)
    models: dict[str, dict[str, np.ndarray]] = {}
    votes: dict[str, int] = {}
    for m in replies:
        try:
            content = m.content
            arrays = from_records(content.array_records["first-model"], content.config_records["first-model-layout"])
        except Exception as exc:  # noqa: BLE001 - as usable_replies: any unreadable reply is that reply's failure
            log.warning("node %s: first model left out: %s: %s", m.metadata.src_node_id, type(exc).__name__, exc)
            continue
        digest = arrays_sha256(arrays)
        models[digest] = arrays
        votes[digest] = votes.get(digest, 0) + 1
    if not votes or 2 * max(votes.values()) <= len(nodes):
        raise RuntimeError(f"no first model is reported by a majority of the {len(nodes)} nodes "
                           f"(reports: {sorted(votes.values(), reverse=True)})")
    return models[max(votes, key=lambda d: votes[d])]
