"""How fast joins may come: a token bucket per key (a connection, an EV id), in bounded memory.

A bucket holds up to `burst` tokens and refills at `per_s` tokens a second; a join takes one, and
a join that finds none is refused. At most `max_keys` buckets are kept: the least recently used is
dropped first. A dropped bucket is a full one when its key comes back, so dropping only ever lets a
join through that a kept bucket might have refused; a caller who cycles through more keys than that
(ids, ports) costs the grid `max_keys` buckets, never more.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

# About 200 bytes a bucket (its key, the entry, the two floats): 4096 of them are under 1 MB.
MAX_KEYS = 4096


@dataclass(slots=True)
class _Bucket:
    tokens: float
    at: float  # when `tokens` was counted (the clock's seconds)


class JoinLimit:
    """Token buckets by key; `take(key)` is False when the key is over its rate."""

    def __init__(self, burst: float, per_s: float, *, max_keys: int = MAX_KEYS,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if burst < 1 or per_s <= 0 or max_keys < 1:
            raise ValueError(f"a join limit needs burst >= 1, per_s > 0 and max_keys >= 1, got "
                             f"{burst}, {per_s}, {max_keys}")
        self.burst, self.per_s, self.max_keys, self._clock = burst, per_s, max_keys, clock
        self._buckets: dict[str, _Bucket] = {}  # least recently used first

    def take(self, key: str) -> bool:
        """Take a token of `key`'s bucket: True if it had one (the join may go on)."""
        now = self._clock()
        bucket = self._buckets.pop(key, None)
        tokens = self.burst if bucket is None else min(self.burst, bucket.tokens + (now - bucket.at) * self.per_s)
        allowed = tokens >= 1
        self._buckets[key] = _Bucket(tokens - 1 if allowed else tokens, now)
        if len(self._buckets) > self.max_keys:
            del self._buckets[next(iter(self._buckets))]
        return allowed

    def wait_s(self, key: str) -> float:
        """How long until `key` may join again (0.0: now)."""
        bucket = self._buckets.get(key)
        if bucket is None:
            return 0.0
        tokens = bucket.tokens + (self._clock() - bucket.at) * self.per_s
        return max(0.0, (1 - tokens) / self.per_s)

    def __len__(self) -> int:
        return len(self._buckets)
