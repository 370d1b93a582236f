"""What the server's tests build: EVs' round replies as the SuperLink hands them to the ServerApp."""

from __future__ import annotations

import numpy as np
from flwr.app import ConfigRecord, Message, MetricRecord, RecordDict

from common.model_record import ARRAYS, LAYOUT, METRICS, layout_key, to_records

GLOBAL = {"actor.w": np.zeros((1, 3, 2), np.float32), "q1.b": np.zeros((1, 4), np.float32)}


def content(ev: int = 0, episodes: int = 2, arrays: dict[str, np.ndarray] | None = None, **metrics) -> RecordDict:
    """The content of EV `ev`'s train reply (client.client_app.train): packed arrays and its metrics."""
    m: dict[str, object] = {"ev": ev, "episodes": episodes, "sum": [-1.0] * episodes, "power": [-0.5] * episodes,
                            "anxiety": [-0.25] * episodes, "grid": [-0.25] * episodes, "mean-sum": -1.0}
    m.update(metrics)
    arrays = {k: v + ev for k, v in GLOBAL.items()} if arrays is None else arrays
    packed, layout = to_records(arrays)
    return RecordDict({ARRAYS: packed, layout_key(ARRAYS): layout, METRICS: MetricRecord(m)})


def with_layout(layout: str) -> RecordDict:
    """A reply whose arrays' layout is `layout` (JSON text from another process)."""
    reply = content()
    reply[layout_key(ARRAYS)] = ConfigRecord({LAYOUT: layout})
    return reply


def reply_from(node: int, reply: RecordDict) -> Message:
    """`reply` as the answer of node `node` to its train message."""
    sent = Message(content=RecordDict(), dst_node_id=node, message_type="train")
    return Message(content=reply, reply_to=sent)


def round_of(uploads: list[dict[str, np.ndarray]]) -> list[Message]:
    """One reply per EV, each from its own node, as the SuperLink hands them to the ServerApp."""
    return [reply_from(100 + ev, content(ev=ev, arrays=arrays)) for ev, arrays in enumerate(uploads)]
