"""How fast a caller may go: a token bucket per key (a connection, an EV id), in bounded memory.

A bucket holds up to `burst` tokens and refills at `per_s` tokens a second. Two uses:

- `take(key)`: a join takes a token, and a join that finds none is refused (the grid's join limit).
- `owe(key)`: a refused request takes a token too, but one that finds none is not refused (it
  already is): the bucket goes into debt, and the request waits until the debt is paid back before
  its refusal is sent (the grid's tarpit). A caller that waits for each answer is then held to
  `per_s` refusals a second, at the cost of a sleeping coroutine; the debt, and so the wait, is at
  most `max_wait_s`.

At most `max_keys` buckets are kept: the least recently used is dropped first. A dropped bucket is
a full one when its key comes back, so dropping only ever lets a request through sooner than a kept
bucket would; a caller who cycles through more keys than that (ids, ports) costs the grid
`max_keys` buckets, never more.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

# About 200 bytes a bucket (its key, the entry, the two floats): 4096 of them are under 1 MB.
MAX_KEYS = 4096


@dataclass(slots=True)
class _Bucket:
    tokens: float  # below 0: a debt, paid back at per_s
    at: float  # when `tokens` was counted (the clock's seconds)


class TokenBuckets:
    """Token buckets by key: `take(key)` is False when the key is over its rate; `owe(key)` says how
    long an over-rate request waits."""

    def __init__(self, burst: float, per_s: float, *, max_wait_s: float = 0.0, max_keys: int = MAX_KEYS,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if burst < 1 or per_s <= 0 or max_keys < 1 or max_wait_s < 0:
            raise ValueError(f"token buckets need burst >= 1, per_s > 0, max_wait_s >= 0 and max_keys >= 1, got "
                             f"{burst}, {per_s}, {max_wait_s}, {max_keys}")
        self.burst, self.per_s, self.max_wait_s, self.max_keys = burst, per_s, max_wait_s, max_keys
        self._clock = clock
        self._buckets: dict[str, _Bucket] = {}  # least recently used first

    def _tokens(self, key: str, now: float) -> float:
        bucket = self._buckets.pop(key, None)
        return self.burst if bucket is None else min(self.burst, bucket.tokens + (now - bucket.at) * self.per_s)

    def _keep(self, key: str, tokens: float, now: float) -> None:
        self._buckets[key] = _Bucket(tokens, now)
        if len(self._buckets) > self.max_keys:
            del self._buckets[next(iter(self._buckets))]

    def take(self, key: str) -> bool:
        """Take a token of `key`'s bucket: True if it had one (the request may go on)."""
        now = self._clock()
        tokens = self._tokens(key, now)
        allowed = tokens >= 1
        self._keep(key, tokens - 1 if allowed else tokens, now)
        return allowed

    def owe(self, key: str) -> float:
        """Take a token of `key`'s bucket, into debt if it has none: the seconds until the debt is paid
        back (0.0 while the bucket had a token; at most `max_wait_s`)."""
        now = self._clock()
        tokens = max(self._tokens(key, now) - 1, -self.per_s * self.max_wait_s)
        self._keep(key, tokens, now)
        return max(0.0, -tokens / self.per_s)

    def wait_s(self, key: str) -> float:
        """How long until `key` has a token again (0.0: now)."""
        bucket = self._buckets.get(key)
        if bucket is None:
            return 0.0
        tokens = bucket.tokens + (self._clock() - bucket.at) * self.per_s
        return max(0.0, (1 - tokens) / self.per_s)

    def __len__(self) -> int:
        return len(self._buckets)
