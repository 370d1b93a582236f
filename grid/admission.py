"""How fast callers may go at the grid service: joins per connection, and the tarpit that slows
the refusals sent to one caller address (token buckets of grid.rate_limit).
"""

from __future__ import annotations

import asyncio

import grpc

from grid.rate_limit import TokenBuckets

# Joins (Join, and each Session or Subscribe stream opened) per connection, before its credential is
# checked, so that a caller cycling EV ids or credentials on one connection gets only so far. The fleet
# may share one connection: gRPC gives a process's channels to one target one connection, so the EVs
# run as threads of one process (a test, the Simulation Engine's workers) join through it, two joins
# each. A connection may then take the whole fleet's joins twice over at once, and one fleet's a second.
JOIN_BURST_PER_EV_OF_FLEET, JOIN_BURST_SPARE, JOINS_PER_S_PER_EV_OF_FLEET = 4, 16, 2.0
# The tarpit. gRPC's Python layer costs the grid about 0.4-0.7 ms of CPU for every call it reads,
# refused or not (bench.grid_load), on the event loop that serves the fleet: callers sending refused
# requests back to back would take most of it. So refusals are counted per caller address (a caller
# that opens a new connection keeps its count), and past num_evs + 16 of them a refusal is sent only
# after a wait that holds the address to 1 refusal a second (at most 5 s each). A real EV is refused
# a few times in a run at most (a submission for a slot that closed, before its re-join to a
# restarted grid), a whole fleet behind one address once each without a wait; answers that are not
# refusals are never slowed, whoever shares the address.
REFUSAL_BURST_PER_EV_OF_FLEET, REFUSAL_BURST_SPARE, REFUSALS_PER_S, MAX_REFUSAL_WAIT_S = 1, 16, 1.0, 5.0


def caller_address(peer: str) -> str:
    """The address of a gRPC peer, without its port: "ipv4:10.0.0.5:41234" -> "ipv4:10.0.0.5",
    "ipv6:[::1]:41234" -> "ipv6:[::1]"; any other form (a unix socket) whole."""
    kind, _, rest = peer.partition(":")
    if kind in ("ipv4", "ipv6") and ":" in rest:
        return f"{kind}:{rest.rsplit(':', 1)[0]}"
    return peer


class Admission:
    """The join limit and the tarpit of one server, for a fleet of `num_evs`; it counts the refusals
    it sends (Health)."""

    def __init__(self, num_evs: int):
        n = num_evs
        self.joins = TokenBuckets(JOIN_BURST_PER_EV_OF_FLEET * n + JOIN_BURST_SPARE, JOINS_PER_S_PER_EV_OF_FLEET * n)
        self.refusals = TokenBuckets(REFUSAL_BURST_PER_EV_OF_FLEET * n + REFUSAL_BURST_SPARE, REFUSALS_PER_S,
                                     max_wait_s=MAX_REFUSAL_WAIT_S)
        self.refused = 0  # refusals sent (Health)
        self.tarpitted = 0  # of them, sent after a wait

    async def refuse(self, context: grpc.aio.ServicerContext, code: grpc.StatusCode, message: str) -> None:
        """End the call with `code`: every refusal of the service goes through here, and a caller
        address over its rate of refusals waits first (the tarpit, REFUSALS_PER_S)."""
        self.refused += 1
        wait_s = self.refusals.owe(caller_address(context.peer()))
        if wait_s > 0:
            self.tarpitted += 1
            await asyncio.sleep(wait_s)
        await context.abort(code, message)

    async def admit(self, context: grpc.aio.ServicerContext) -> None:
        """Count a join on this connection: RESOURCE_EXHAUSTED over the join rate. Nothing of the
        request is used, so it answers the same for any EV id or credential (none can be probed)."""
        peer = context.peer()
        if not self.joins.take(peer):
            limit = self.joins
            await self.refuse(context, grpc.StatusCode.RESOURCE_EXHAUSTED,
                               f"too many joins on this connection ({peer}): at most {limit.burst:g} at once and "
                               f"{limit.per_s:g} a second; try again in {limit.wait_s(peer):.1f} s")
