"""An EV's reply to a training round, checked before it reaches FedAvg or the metrics.

A SuperNode's reply crosses a trust boundary: a ClientApp of another version, a bug, or a node that
claims another EV's partition would otherwise raise deep inside `fedavg` (a missing array, another
shape) or in the metrics writer, and end the run for every EV. `read_reply` turns each such reply
into a ValueError that names the field, so the ServerApp leaves that EV out of the round, as it does
an error reply, and logs why.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np
from flwr.app import Message
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from common.model_record import ARRAYS, METRICS, from_records, layout_key

log = logging.getLogger("fedv2g.server")

# No weight of a trained actor or critic comes near this: PyTorch initialises them within 1/sqrt(fan_in)
# and Adam moves each by about its learning rate (1e-4..3e-4) per step, so even the paper's 720,000
# updates move one by at most about 200. A value beyond it is a broken or hostile upload, which FedAvg
# would carry into every EV's model.
MAX_ABS_WEIGHT = 1e4


class RoundMetrics(BaseModel):
    """The `metrics` MetricRecord of a ClientApp's train reply (client.client_app.train)."""

    model_config = ConfigDict(extra="allow", frozen=True, populate_by_name=True,
                              alias_generator=lambda name: name.replace("_", "-"))

    ev: int = Field(ge=0, description="the EV's partition id")
    episodes: int = Field(ge=1, description="episodes it ran this round")
    sum: list[float] = Field(description="per episode: total reward, eq. (17)")
    power: list[float] = Field(description="per episode: power reward, eq. (11)")
    anxiety: list[float] = Field(description="per episode: anxiety reward, eq. (14)")
    grid: list[float] = Field(description="per episode: grid reward, eq. (16)")
    mean_sum: float = Field(description="mean of `sum`")
    updates: int = Field(0, ge=0, description="gradient updates the EV's agent has made so far (0: still warming up)")
    idle: list[int] = Field(default_factory=list, description="per episode: the EV's slots the grid did not count "
                            "(empty in replies of ClientApps that do not report them)")
    replay: int | None = Field(None, ge=0, description="transitions in the EV's replay buffer at the round's end")

    @model_validator(mode="after")
    def _one_value_per_episode(self) -> RoundMetrics:
        for name in ("sum", "power", "anxiety", "grid"):
            values = getattr(self, name)
            if len(values) != self.episodes:
                raise ValueError(f"{name} has {len(values)} values for {self.episodes} episodes")
            if not all(np.isfinite(values)):
                raise ValueError(f"{name} holds a non-finite value: {values}")
        if self.idle and (len(self.idle) != self.episodes or min(self.idle) < 0):
            raise ValueError(f"idle must hold one count >= 0 per episode, got {self.idle}")
        return self

    def row(self) -> dict[str, Any]:
        """The metrics as the ServerApp records them (kebab-case keys, as sent)."""
        return self.model_dump(by_alias=True)


def read_reply(
    content: Any, *, num_evs: int, reference: Mapping[str, np.ndarray] | None, with_arrays: bool | None = None
) -> tuple[RoundMetrics, dict[str, np.ndarray] | None]:
    """The metrics and (``with_arrays``, by default when `reference` is given) the uploaded arrays of one reply.

    `reference`: the round's global arrays; every upload must hold the same names and shapes. Uploaded
    values must be finite. ValueError naming what is wrong otherwise.
    """
    if METRICS not in content.metric_records:
        raise ValueError(f"no {METRICS!r} record (records: {sorted(content.metric_records)})")
    try:
        metrics = RoundMetrics.model_validate(dict(content.metric_records[METRICS]))
    except ValidationError as exc:
        raise ValueError(f"metrics: {exc}") from None
    if metrics.ev >= num_evs:
        raise ValueError(f"metrics: ev {metrics.ev} outside the run's EVs 0..{num_evs - 1}")
    if not (reference is not None if with_arrays is None else with_arrays):
        return metrics, None
    if ARRAYS not in content.array_records or layout_key(ARRAYS) not in content.config_records:
        raise ValueError(f"EV {metrics.ev}: no {ARRAYS!r} and {layout_key(ARRAYS)!r} records to average")
    try:
        arrays = from_records(content.array_records[ARRAYS], content.config_records[layout_key(ARRAYS)])
    except ValueError as exc:
        raise ValueError(f"EV {metrics.ev}: {exc}") from None
    if reference is not None:
        missing, extra = sorted(set(reference) - set(arrays)), sorted(set(arrays) - set(reference))
        if missing or extra:
            raise ValueError(f"EV {metrics.ev}: arrays differ from the global model's: missing {missing}, "
                             f"extra {extra}")
        for name, ref in reference.items():
            if arrays[name].shape != np.shape(ref):
                raise ValueError(f"EV {metrics.ev}: array {name!r} has shape {arrays[name].shape}, "
                                 f"the global model's is {np.shape(ref)}")
    for name, value in arrays.items():
        if not np.all(np.isfinite(value)):
            raise ValueError(f"EV {metrics.ev}: array {name!r} holds non-finite values")
        largest = float(np.max(np.abs(value))) if value.size else 0.0
        if largest > MAX_ABS_WEIGHT:
            raise ValueError(f"EV {metrics.ev}: array {name!r} holds |values| up to {largest:.3g}, beyond any "
                             f"trained weight ({MAX_ABS_WEIGHT:g})")
    return metrics, arrays


Layout = tuple[tuple[str, tuple[int, ...]], ...]


def layout_of(arrays: Mapping[str, np.ndarray]) -> Layout:
    """Names and shapes of an upload, comparable between replies."""
    return tuple(sorted((name, tuple(np.shape(a))) for name, a in arrays.items()))


def fleet_layout(uploads: Mapping[int, Mapping[str, np.ndarray]]) -> Layout | None:
    """The layout most uploads share (ties: the one of the lowest EV index); None without uploads.

    Round 0 of a federated run has no global model on the server (each EV starts from the fleet's
    first model, which it builds itself), so replies are checked against each other instead."""
    counts: dict[Layout, list[int]] = {}
    for ev in sorted(uploads):
        counts.setdefault(layout_of(uploads[ev]), []).append(ev)
    if not counts:
        return None
    return max(counts, key=lambda lay: (len(counts[lay]), -counts[lay][0]))


class UsableReply(NamedTuple):
    """A reply the round can use: the message, its checked metrics and (federated) its unpacked arrays."""

    message: Message
    metrics: RoundMetrics
    arrays: dict[str, np.ndarray] | None


def usable_replies(rnd: int, replies: list[Message], num_evs: int, reference: Mapping[str, np.ndarray] | None,
                   federated: bool | None = None, bound: dict[int, int] | None = None) -> list[UsableReply]:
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
    good: dict[int, UsableReply] = {}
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
        good[metrics.ev] = UsableReply(m, metrics, arrays)
    if federated and reference is None:
        shared = fleet_layout({ev: reply.arrays for ev, reply in good.items() if reply.arrays is not None})
        for ev in sorted(good):
            arrays = good[ev].arrays
            if arrays is not None and layout_of(arrays) != shared:
                log.warning("round %d: EV %d: reply left out: its arrays' names or shapes differ from those most "
                            "EVs sent", rnd, ev)
                del good[ev]
    return [good[ev] for ev in sorted(good)]
