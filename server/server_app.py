"""Flower ServerApp: the rounds of Algorithm 2 through a Flower Strategy (server.aggregation).

One round: wait for every EV's SuperNode, let the strategy pick the nodes (all of them) and keep
what its aggregation needs, send the global actor and critics (fedsac; the other algorithms train
independently and send none), collect each EV's weights and per-episode rewards, aggregate with
the run's rule (`strategy`: FedAvg by default, a robust rule or central DP on request), write a
checkpoint and the round's metrics. A reply that is an error, that is malformed (server.replies),
or that never comes (a vanished EV), is left out: the round goes on.

The initial global model is EV 0's initial weights: the local engine starts every EV of a fedsac
run from the same, so both paths begin at one point (docs/modeling-choices.md). Each EV builds it
from the run seed; a strategy that must know it in round 0 (server-side DP clipping) asks the
nodes for it first and takes the one most of them report.
With `grid-spawn`, the ServerApp starts the grid service for the run (the Simulation Engine's
`flwr run .`) and stops it at the end.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import IO

import numpy as np
from flwr.app import ConfigRecord, Context, Message, RecordDict
from flwr.serverapp import Grid, ServerApp

from common.algorithms import algorithm
from common.logs import log_fedv2g
from common.model_wire import from_records, to_records
from common.processes import Restarting
from common.reaper import start_reaper
from common.run_config import RUN_CONFIG_FILE, FlowerRunConfig, check_resume, numbered_files
from common.tracking import add_scalars, tensorboard
from server.aggregation import aggregate, make_strategy, needs_reference, train_nodes
from server.replies import RoundMetrics, fleet_layout, layout_of, read_reply
from server.sim_patch import widen_simulation_thread_pool

log = logging.getLogger("fedv2g.server")
app = ServerApp()
widen_simulation_thread_pool()  # no effect outside the Simulation Engine's process


def arrays_sha256(arrays: Mapping[str, np.ndarray] | None) -> str:
    """sha256 over named arrays in name order (name, dtype, shape, bytes); '' for none."""
    if not arrays:
        return ""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_round(out: Path, rnd: int, arrays: dict[str, np.ndarray] | None, rows: list[dict],
               started_from: str = "") -> Path:
    """Round `rnd`'s checkpoint: round-NNN.json (the replies' metrics, the sha256 of the global model
    the round started from and of the one it made), then global-round-NNN.npz, what a resumed run
    reads. Each file is written whole under another name and renamed: a kill leaves no half file."""
    out.mkdir(parents=True, exist_ok=True)
    record = {"round": rnd, "started-from-sha256": started_from, "global-sha256": arrays_sha256(arrays),
              "replies": rows}
    _replace(out / f"round-{rnd:03d}.json", lambda f: f.write(json.dumps(record, indent=1).encode()))
    path = out / f"global-round-{rnd:03d}.npz"
    _replace(path, lambda f: np.savez(f, **(arrays or {})))
    return path


def _replace(path: Path, write: Callable[[IO[bytes]], object]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as f:
        write(f)
    os.replace(tmp, path)


def check_or_save_run_config(out: Path, cfg: FlowerRunConfig) -> None:
    """Record the run config in `out`; a resumed run must first not change the recorded run's identity."""
    if cfg.resume:
        check_resume(cfg, out)  # nothing recorded: nothing to check against
    out.mkdir(parents=True, exist_ok=True)
    (out / RUN_CONFIG_FILE).write_text(json.dumps(cfg.to_flower(), indent=1))


def last_round(out: Path) -> tuple[int, dict[str, np.ndarray] | None]:
    done = numbered_files(out, "global-round-*.npz")
    if not done:
        return -1, None
    rnd, path = done[-1]
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files} or None
    return rnd, arrays


@contextlib.contextmanager
def spawned_grid(cfg: FlowerRunConfig) -> Iterator[Restarting | None]:
    """`fedv2g grid serve` for this run, when asked for: started again if it dies during the run (as
    a resumed run's grid, which opens at a round's first episode, where the EVs replay their round:
    client.rounds), stopped whatever happens."""
    if not cfg.grid_spawn:
        yield None
        return
    from grid.service import kept_grid

    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # the grid reads the run config as every EV does (common.task)
    with (out / "grid.log").open("a") as log_file, kept_grid(cfg, log_file) as grid:
        yield grid


# What a user runs once so that Flower's Simulation Engine gives every EV a SuperNode of its own and
# runs all of them at once (one CPU each: the grid's slot barrier needs every EV stepping together).
SIMULATION_FEDERATION = ("--federation-config \"num-supernodes={n} client-resources-num-cpus=1 "
                         "init-args-num-cpus={n}\"")


class FederationTooSmallError(RuntimeError):
    """The Simulation Engine's federation has fewer SuperNodes than the run has EVs."""


def in_simulation(grid: Grid) -> bool:
    """Whether this ServerApp runs in Flower's Simulation Engine (its in-process grid), where every
    SuperNode of the federation is registered at once, so the federation's size is known."""
    from flwr.superlink.grid.inmemory_grid import InMemoryGrid

    return isinstance(grid, InMemoryGrid)


def wait_for_nodes(grid: Grid, n: int, timeout_s: float, *, simulation: bool = False) -> list[int]:
    """The connected SuperNodes once `n` are there, or after `timeout_s` those that are (a deployment's
    EVs may still be starting). In the Simulation Engine a federation of fewer than `n` SuperNodes
    can never grow: FederationTooSmallError at once, naming the option that fixes it."""
    deadline = time.monotonic() + timeout_s
    last_said, seen = 0.0, -1
    while True:
        nodes = sorted(grid.get_node_ids())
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


@app.main()
def main(grid: Grid, context: Context) -> None:
    log_fedv2g()
    start_reaper(os.getpid())  # `flwr stop` kills this process: what it started goes with it
    cfg = FlowerRunConfig.from_flower(context.run_config)
    simulation = in_simulation(grid)
    federated = algorithm(cfg.algo).federated
    out = Path(cfg.out_dir)
    check_or_save_run_config(out, cfg)
    # Before the first average there is no global model here: each EV starts round 0 from the fleet's
    # first model (Algorithm 2, line 1), which it builds itself (client.training.first_global_model).
    start, global_arrays = last_round(out) if cfg.resume else (-1, None)
    if start >= 0:
        log.info("resuming after round %d, global model sha256 %s", start, arrays_sha256(global_arrays))
        rebuild_metrics(out / "metrics.csv", start)
    strategy = make_strategy(cfg)
    bound: dict[int, int] = {}  # node id -> the EV index its first usable reply named
    empty_rounds = 0  # rounds in a row with no usable reply
    board = tensorboard(out / "tensorboard")
    with spawned_grid(cfg), contextlib.closing(board) if board is not None else contextlib.nullcontext():
        for rnd in range(start + 1, cfg.num_server_rounds):
            nodes = wait_for_nodes(grid, cfg.num_evs, cfg.nodes_timeout_s, simulation=simulation)
            for gone in set(bound) - set(nodes):  # a node that left frees its EV (a restarted SuperNode's new id)
                del bound[gone]
            if federated and global_arrays is None and needs_reference(cfg):
                global_arrays = first_model(grid, nodes, cfg.round_timeout_s)
            conf = {"round": rnd, "episodes": cfg.episodes_per_round, "first-episode": rnd * cfg.episodes_per_round}
            content = RecordDict({"config": ConfigRecord(conf)})
            if federated and global_arrays is not None:
                content["global"], content["global-layout"] = to_records(global_arrays)  # one object on the wire
            chosen = train_nodes(strategy, rnd, global_arrays if federated else None, conf, grid)
            started_from = arrays_sha256(global_arrays) if federated else ""
            messages = [Message(content=content, dst_node_id=node, message_type="train") for node in chosen]
            t0 = time.perf_counter()
            replies = list(grid.send_and_receive(messages, timeout=cfg.round_timeout_s))
            good = usable_replies(rnd, replies, cfg.num_evs, global_arrays if federated else None, federated, bound)
            empty_rounds = count_empty(rnd, empty_rounds, bool(good), replies, len(chosen), cfg)
            rows = [metrics.row() for metrics, _ in good]
            if federated and good:
                merged = aggregate(strategy, rnd, [arrays for _, arrays in good if arrays is not None])
                if merged is None:
                    log.warning("round %d: strategy %s made no global model from %d replies; the previous one "
                                "stays", rnd, cfg.strategy, len(good))
                global_arrays = merged if merged is not None else global_arrays
            save_round(out, rnd, global_arrays, rows, started_from)
            mean = float(np.mean([r["mean-sum"] for r in rows])) if rows else float("nan")
            updates = [r["updates"] for r in rows] or [0]
            log.info("round %d: %d/%d EVs replied in %.1f s, mean episode sum reward %.2f, gradient updates per "
                     "EV %d to %d", rnd, len(good), len(chosen), time.perf_counter() - t0, mean, min(updates),
                     max(updates))
            _append_metrics(out / "metrics.csv", rnd, rows)
            add_scalars(board, "round", round_scalars(rows, len(chosen)), rnd)


class NoUsableReplyError(RuntimeError):
    """A round (round 0, or `max-empty-rounds` rounds in a row) in which no EV's reply could be used."""


def count_empty(rnd: int, empty_rounds: int, usable: bool, replies: list[Message], asked: int,
                cfg: FlowerRunConfig) -> int:
    """Rounds in a row without a usable reply, this one counted; NoUsableReplyError once that is round 0
    or `max-empty-rounds` rounds (a run that learns nothing fails instead of going on)."""
    empty = 0 if usable else empty_rounds + 1
    if empty and (rnd == 0 or empty >= cfg.max_empty_rounds):
        raise NoUsableReplyError(no_reply_reason(rnd, empty, replies, asked, cfg.round_timeout_s))
    return empty


def no_reply_reason(rnd: int, empty_rounds: int, replies: list[Message], asked: int, timeout_s: float) -> str:
    """Why a run stops for want of replies: the first ClientApp error, or that none came in time."""
    which = f"round {rnd}" if empty_rounds == 1 else f"rounds {rnd - empty_rounds + 1} to {rnd}"
    errors = [m for m in replies if m.has_error()]
    if errors:
        first = errors[0]
        why = (f"{len(errors)} of {asked} EVs replied with an error; the first (node {first.metadata.src_node_id}): "
               f"{first.error.reason}")
    elif replies:
        why = f"the {len(replies)} replies of {asked} EVs were left out (see the warnings above)"
    else:
        why = f"none of the {asked} EVs replied within round-timeout-s = {timeout_s:g} s"
    return f"{which}: no usable reply, nothing was learned: {why}"


def first_model(grid: Grid, nodes: list[int], timeout_s: float) -> dict[str, np.ndarray]:
    """The fleet's first global model (Algorithm 2, line 1) as most nodes report it: every honest EV
    builds the same one from the run seed (client.client_app.query), so one node cannot choose it."""
    ask = RecordDict({"config": ConfigRecord({"first-model": 1})})
    replies = grid.send_and_receive([Message(content=ask, dst_node_id=n, message_type="query") for n in nodes],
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


def usable_replies(rnd: int, replies: list[Message], num_evs: int, reference: dict[str, np.ndarray] | None,
                   federated: bool | None = None, bound: dict[int, int] | None = None,
                   ) -> list[tuple[RoundMetrics, dict[str, np.ndarray] | None]]:
    """The round's replies that FedAvg and the metrics can use, in EV order (as the local engine
    averages along its agent axis); each one left out is logged with the reason.

    Left out: an error reply, one that server.replies.read_reply refuses (missing or malformed
    metrics, arrays of another name or shape than `reference`, non-finite values), a second reply for
    an EV already counted, and in a federated round without a reference (round 0) arrays whose layout
    is not the one most replies share. `federated` defaults to "a reference is given".

    `bound` (node id -> EV index, kept by the caller across rounds): a node is bound to the EV its
    first usable reply named; a later reply of that node naming another EV is left out, and so is a
    reply naming an EV that another node is bound to.
    """
    federated = reference is not None if federated is None else federated
    good: dict[int, tuple[RoundMetrics, dict[str, np.ndarray] | None]] = {}
    for m in replies:
        node = m.metadata.src_node_id
        if not m.has_content():
            log.warning("round %d: node %s replied with an error: %s", rnd, node,
                        m.error.reason if m.has_error() else "no content")
            continue
        try:
            metrics, arrays = read_reply(m.content, num_evs=num_evs, reference=reference, with_arrays=federated)
        except Exception as exc:  # noqa: BLE001 - any reply that cannot be read (an infinite dimension's
            # OverflowError, deeply nested layout JSON's RecursionError, ...) is that reply's failure alone
            log.warning("round %d: node %s: reply left out: %s: %s", rnd, node, type(exc).__name__, exc)
            continue
        if metrics.ev in good:
            log.warning("round %d: node %s: a second reply for EV %d left out", rnd, node, metrics.ev)
            continue
        if bound is not None:
            owner = {ev: n for n, ev in bound.items()}.get(metrics.ev, node)
            if bound.get(node, metrics.ev) != metrics.ev:
                log.warning("round %d: node %s: reply for EV %d left out: the node is EV %d's", rnd, node,
                            metrics.ev, bound[node])
                continue
            if owner != node:
                log.warning("round %d: node %s: reply for EV %d left out: that EV is node %s's", rnd, node,
                            metrics.ev, owner)
                continue
            bound[node] = metrics.ev
        good[metrics.ev] = (metrics, arrays)
    if federated and reference is None:
        shared = fleet_layout({ev: arrays for ev, (_, arrays) in good.items() if arrays is not None})
        for ev in sorted(good):
            arrays = good[ev][1]
            if arrays is not None and layout_of(arrays) != shared:
                log.warning("round %d: EV %d: reply left out: its arrays' names or shapes differ from those most "
                            "EVs sent", rnd, ev)
                del good[ev]
    return [good[ev] for ev in sorted(good)]


def round_scalars(rows: list[dict], asked: int) -> dict[str, float]:
    """A round's dashboard values: how many EVs replied (and of how many), the EVs' mean episode reward
    and its parts, and the least gradient updates an EV has made."""
    values: dict[str, float] = {"replies": len(rows), "asked": asked}
    if rows:
        for part in ("sum", "power", "anxiety", "grid"):
            values[f"mean-{part}"] = float(np.mean([np.mean(r[part]) for r in rows]))
        values["min-updates"] = float(min(r["updates"] for r in rows))
    return values


def rebuild_metrics(path: Path, last: int) -> None:
    """metrics.csv of rounds 0..last from their round files (a run killed between a round's checkpoint
    and its metrics rows, or after a later round's rows, resumes with exactly the saved rounds' rows)."""
    path.unlink(missing_ok=True)
    for rnd, file in numbered_files(path.parent, "round-*.json"):
        if rnd <= last:
            _append_metrics(path, rnd, json.loads(file.read_text())["replies"])


def _append_metrics(path: Path, rnd: int, rows: list[dict]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.writer(f)
        if new:
            writer.writerow(["round", "ev", "episode_in_round", "sum", "power", "anxiety", "grid"])
        for r in rows:
            for j, s in enumerate(r["sum"]):
                writer.writerow([rnd, r["ev"], j, s, r["power"][j], r["anxiety"][j], r["grid"][j]])
