"""The run's Flower Strategy: Algorithm 2's round, driven by Flower's `Strategy.start`.

`FleetStrategy` wraps the aggregation rule the run config names (server.aggregation.make_rule:
FedAvg, a robust rule, central DP), as Flower's DP strategies wrap theirs:

* `configure_train` waits until every EV's SuperNode is there (server.nodes), lets the rule choose
  the nodes (all of them) and keep what its aggregation needs (server-side clipping's global
  model), and gives each chosen message the round's episodes and, for the federated algorithms,
  the global actor and critics packed as one array (common.model_record);
* `aggregate_train` keeps the replies server.replies accepts (one per EV, each node bound to the EV
  its first usable reply named), hands their unpacked arrays to the rule under the rule's own keys,
  writes the round's checkpoint and metrics (server.checkpoints), and fails the run once no reply
  was usable in round 0 or in `max-empty-rounds` rounds in a row;
* no federated evaluation: the held-out test is `fedv2g evaluate` on a round's global model.

The initial global model is EV 0's initial weights: the local engine starts every EV of a fedsac run
from the same, so both paths begin at one point (docs/modeling-choices.md). Each EV builds it from
the run seed; a rule that must know it in round 0 (server-side DP clipping) asks the nodes first.

Flower numbers the rounds of one `start` from 1; the run's round is `first_round + server_round - 1`,
so that a resumed run goes on with the round after its last checkpoint.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from flwr.app import ArrayRecord, ConfigRecord, Message, MetricRecord, RecordDict
from flwr.serverapp import Grid as FlowerGrid
from flwr.serverapp.strategy import Strategy

from common.algorithms import algorithm
from common.model_record import METRICS, layout_key, to_records
from common.run_spec import RunSpec
from common.tracking import add_scalars
from server.aggregation import NamedArrays, base_rule, named_arrays, needs_reference, to_array_record
from server.checkpoints import METRICS_FILE, append_metrics, arrays_sha256, save_round
from server.nodes import first_model, in_simulation, wait_for_nodes
from server.replies import UsableReply, usable_replies

log = logging.getLogger("fedv2g.server")


class NoUsableReplyError(RuntimeError):
    """A round (round 0, or `max-empty-rounds` rounds in a row) in which no EV's reply could be used."""


class FleetStrategy(Strategy):
    """The rounds of one distributed run: `rule` aggregates, this strategy talks to the fleet."""

    def __init__(self, cfg: RunSpec, rule: Strategy, *, first_round: int = 0, board: Any = None):
        self.cfg, self.rule, self.first_round, self.board = cfg, rule, first_round, board
        keys = base_rule(rule)
        self.arrayrecord_key, self.configrecord_key = keys.arrayrecord_key, keys.configrecord_key
        self.weighted_by_key = keys.weighted_by_key
        self.federated = algorithm(cfg.algo).federated
        self.out = Path(cfg.out_dir)
        self.global_arrays: NamedArrays | None = None  # the model the current round started from
        self.bound: dict[int, int] = {}  # node id -> the EV index its first usable reply named
        self.empty_rounds = 0  # rounds in a row with no usable reply
        self.asked, self.sent_at = 0, 0.0

    def run_round(self, server_round: int) -> int:
        return self.first_round + server_round - 1

    def configure_train(self, server_round: int, arrays: ArrayRecord, config: ConfigRecord,
                        grid: FlowerGrid) -> Iterable[Message]:
        cfg, rnd = self.cfg, self.run_round(server_round)
        nodes = wait_for_nodes(grid, cfg.num_evs, cfg.nodes_timeout_s, simulation=in_simulation(grid))
        for gone in set(self.bound) - set(nodes):  # a node that left frees its EV (a restarted SuperNode's new id)
            del self.bound[gone]
        if self.federated and self.global_arrays is None and len(arrays):  # a resumed run's last model
            self.global_arrays = named_arrays(arrays)
        if self.federated and self.global_arrays is None and needs_reference(cfg):
            self.global_arrays = first_model(grid, nodes, cfg.round_timeout_s)
        conf = {**config, "round": rnd, "episodes": cfg.episodes_per_round,
                "first-episode": rnd * cfg.episodes_per_round}
        content = RecordDict({self.configrecord_key: ConfigRecord(conf)})
        if self.global_arrays is not None:  # one packed array on the wire
            content[self.arrayrecord_key], content[layout_key(self.arrayrecord_key)] = to_records(self.global_arrays)
        # the rule chooses the nodes and keeps what its aggregation needs (the clipping reference)
        chosen = list(self.rule.configure_train(rnd, to_array_record(self.global_arrays or {}),
                                                ConfigRecord(dict(conf)), grid))
        for message in chosen:
            message.content = content
        self.asked, self.sent_at = len(chosen), time.perf_counter()
        return sorted(chosen, key=lambda m: m.metadata.dst_node_id)

    def aggregate_train(self, server_round: int, replies: Iterable[Message],
                        ) -> tuple[ArrayRecord | None, MetricRecord | None]:
        cfg, rnd, replies = self.cfg, self.run_round(server_round), list(replies)
        reference = self.global_arrays if self.federated else None
        good = usable_replies(rnd, replies, cfg.num_evs, reference, self.federated, self.bound)
        self.empty_rounds = count_empty(rnd, self.empty_rounds, bool(good), replies, self.asked, cfg)
        rows = [reply.metrics.row() for reply in good]
        started_from = arrays_sha256(self.global_arrays) if self.federated else ""
        merged = self.merge(rnd, good) if self.federated and good else None
        if self.federated and good and merged is None:
            log.warning("round %d: strategy %s made no global model from %d replies; the previous one stays",
                        rnd, cfg.strategy, len(good))
        self.global_arrays = merged if merged is not None else self.global_arrays
        save_round(self.out, rnd, self.global_arrays if self.federated else None, rows, started_from)
        mean = float(np.mean([r["mean-sum"] for r in rows])) if rows else float("nan")
        updates = [r["updates"] for r in rows] or [0]
        log.info("round %d: %d/%d EVs replied in %.1f s, mean episode sum reward %.2f, gradient updates per "
                 "EV %d to %d", rnd, len(good), self.asked, time.perf_counter() - self.sent_at, mean, min(updates),
                 max(updates))
        append_metrics(self.out / METRICS_FILE, rnd, rows)
        scalars = round_scalars(rows, self.asked)
        add_scalars(self.board, "round", scalars, rnd)
        return (to_array_record(merged) if merged is not None else None), MetricRecord(scalars)

    def merge(self, rnd: int, good: list[UsableReply]) -> NamedArrays | None:
        """The rule's global model from the round's accepted replies (EV order), each array in the
        uploads' dtype; None when the rule makes none (too few replies for Bulyan, say). Each reply's
        content becomes what the rule reads: its unpacked arrays and an equal weight."""
        for reply in good:
            reply.message.content = RecordDict({self.arrayrecord_key: to_array_record(reply.arrays or {}),
                                                METRICS: MetricRecord({self.weighted_by_key: 1})})
        arrays, _ = self.rule.aggregate_train(rnd, [reply.message for reply in good])
        if arrays is None:
            return None
        first = good[0].arrays or {}
        return {name: np.asarray(arrays[name].numpy(), dtype=np.asarray(first[name]).dtype) for name in first}

    def configure_evaluate(self, server_round: int, arrays: ArrayRecord, config: ConfigRecord,
                           grid: FlowerGrid) -> Iterable[Message]:
        return []

    def aggregate_evaluate(self, server_round: int, replies: Iterable[Message]) -> MetricRecord | None:
        return None

    def summary(self) -> None:
        log.info("FleetStrategy: %s over %d EVs, rounds %d to %d, aggregation:", self.cfg.algo, self.cfg.num_evs,
                 self.first_round, self.cfg.num_server_rounds - 1)
        self.rule.summary()


def count_empty(rnd: int, empty_rounds: int, usable: bool, replies: list[Message], asked: int,
                cfg: RunSpec) -> int:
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


def round_scalars(rows: list[dict], asked: int) -> dict[str, float]:
    """A round's dashboard values: how many EVs replied (and of how many), the EVs' mean episode reward
    and its parts, and the least gradient updates an EV has made."""
    values: dict[str, float] = {"replies": len(rows), "asked": asked}
    if rows:
        for part in ("sum", "power", "anxiety", "grid"):
            values[f"mean-{part}"] = float(np.mean([np.mean(r[part]) for r in rows]))
        values["min-updates"] = float(min(r["updates"] for r in rows))
    return values
