"""Named model arrays <-> one Flower ArrayRecord holding a single flat array and its layout.

Why one array: Flower 1.42 moves every Array of a message as its own object, one HTTP request
each way through the SuperLink. The actor and both critics are 28 arrays, so a round of 3 EVs was
about 170 object requests. Measured with
`fedv2g launch --local --num-evs 3 --num-server-rounds 1 --episodes-per-round 3` with 2 CPU cores: from
the grid's last slot to the ServerApp holding every reply, 10-13 s before and
2.6-3.4 s packed; the round 27.6 s -> 12.5-13.2 s, the whole launch 55.8 s -> 32-36 s.

The layout (names, shapes, dtype) travels beside it in a ConfigRecord, so the receiver checks
what it unpacks against its own model (server.replies) instead of trusting positions.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np

FLAT = "flat"  # the one array of a packed model's ArrayRecord
LAYOUT = "layout"  # ConfigRecord key of its layout (JSON)
MAX_LAYOUT_CHARS = 1 << 16  # the actor's and critics' layout is about 1,500 characters

# The run's message keys: Flower's own (a strategy's arrayrecord_key and configrecord_key, the
# MetricRecord of a reply). A packed model's layout travels under its ArrayRecord's key + "-layout".
ARRAYS = "arrays"
CONFIG = "config"
METRICS = "metrics"


def layout_key(key: str) -> str:
    """The ConfigRecord key of the layout of the packed model under ArrayRecord key `key`."""
    return f"{key}-layout"


def pack(named: Mapping[str, np.ndarray]) -> tuple[np.ndarray, str]:
    """(one contiguous 1-D array, its layout as JSON) for named arrays of one dtype, in their order."""
    if not named:
        raise ValueError("pack: no arrays")
    dtypes = {np.asarray(a).dtype.str for a in named.values()}
    if len(dtypes) != 1:
        raise ValueError(f"pack: arrays must share one dtype, got {sorted(dtypes)}")
    layout = {"dtype": dtypes.pop(), "arrays": [[name, list(np.shape(a))] for name, a in named.items()]}
    flat = np.concatenate([np.asarray(a).reshape(-1) for a in named.values()])
    return np.ascontiguousarray(flat), json.dumps(layout)


def unpack(flat: np.ndarray, layout: str) -> dict[str, np.ndarray]:
    """Inverse of `pack`; ValueError when the layout is malformed or does not fit the array (a layout
    comes from another process: whatever it holds, even an infinite dimension or JSON nested beyond
    Python's recursion limit, is this error)."""
    if len(layout) > MAX_LAYOUT_CHARS:
        raise ValueError(f"model layout is {len(layout)} characters long, more than any model's ({MAX_LAYOUT_CHARS})")
    try:
        doc: Any = json.loads(layout)
        dtype = np.dtype(doc["dtype"])
        entries = [(str(name), tuple(int(d) for d in shape)) for name, shape in doc["arrays"]]
    except (ValueError, TypeError, KeyError, OverflowError, RecursionError) as exc:
        raise ValueError(f"model layout is malformed: {type(exc).__name__}: {exc}") from None
    if any(d < 0 for _, shape in entries for d in shape):
        raise ValueError("model layout is malformed: a negative dimension")
    sizes = [int(np.prod(shape)) for _, shape in entries]
    flat = np.asarray(flat)
    if flat.ndim != 1 or flat.dtype != dtype or flat.size != sum(sizes):
        raise ValueError(f"packed model holds {flat.size} values of {flat.dtype} (shape {flat.shape}); its layout "
                         f"needs a 1-D array of {sum(sizes)} values of {dtype}")
    out, start = {}, 0
    for (name, shape), size in zip(entries, sizes, strict=True):
        out[name] = flat[start:start + size].reshape(shape)
        start += size
    return out


def to_records(named: Mapping[str, np.ndarray]) -> tuple[Any, Any]:
    """(ArrayRecord, ConfigRecord) of a packed model, for a Flower message."""
    from flwr.app import Array, ArrayRecord, ConfigRecord

    flat, layout = pack(named)
    return ArrayRecord({FLAT: Array(flat)}), ConfigRecord({LAYOUT: layout})


def from_records(arrays: Any, config: Any) -> dict[str, np.ndarray]:
    """The named arrays of a packed model's records; ValueError naming what is missing."""
    if FLAT not in arrays or LAYOUT not in config:
        raise ValueError(f"a packed model needs array {FLAT!r} and config {LAYOUT!r}; got arrays "
                         f"{sorted(arrays)} and config {sorted(config)}")
    return unpack(arrays[FLAT].numpy(), str(config[LAYOUT]))
