"""Who is in the fleet: each EV's credential, its joins, its broadcast stream and whether the clock waits
for it (`Membership`, a part of grid.clock.GridClock).

An EV joins with its credential (`ev_token`, HMAC-SHA256 of its id under the grid's secret: the launcher
and deploy/credentials.py make each EV's from here), at its own stations or at the fleet's stations for
EV K. A connection that drops makes it "absent" (not waited for) until it submits or joins again; one
that ends its round early (it left, or was refused, mid-episode) is waited for again at the next round's
first episode.
"""

from __future__ import annotations

import hashlib
import hmac
import re

import numpy as np

from common.ev_world.config import FleetConfig
from common.ev_world.drivers import ev_station_buses
from grid.clock_state import ClockState, EVMember
from grid.errors import ClockError
from grid.slot_result import Listener


def ev_order(ev_id: str) -> tuple[int, int, str]:
    """A fleet's EVs in their index order (ev-2 before ev-10); other names after them, by name."""
    head, _, number = ev_id.rpartition("-")
    return (0, int(number), head) if number.isdigit() else (1, 0, ev_id)


def ev_token(secret: bytes, ev_id: str) -> str:
    """Each EV's credential: HMAC-SHA256 of its id under the grid's secret.

    The launcher hands each EV only its own token, so an EV cannot act for another, and the grid
    needs to keep only the secret.
    """
    return hmac.new(secret, ev_id.encode(), hashlib.sha256).hexdigest()


# Joins of one EV (its credential's holder): a client process takes two when it starts or reconnects
# (Join, then its Session or Subscribe stream), so 16 at once are 8 restarts back to back, and 2 a
# second one restart each second, sustained. A loop that joins as fast as it can gets this far, no further.
JOIN_BURST_PER_EV = 16
JOINS_PER_S_PER_EV = 2.0


class Membership(ClockState):
    """The fleet's side of the clock: credentials, joins, streams, leaving (grid.clock.GridClock)."""

    def authenticate(self, ev_id: str, token: str) -> None:
        """Check `token` against `ev_id`'s credential (a grid without a secret is open).

        Compared as UTF-8 bytes in constant time, so any text (non-ASCII included) is a wrong
        credential, not an error. A wrong credential gets UNAUTHENTICATED whether or not the grid
        knows the EV, and is checked before anything else about the request, so that EV ids cannot
        be enumerated and no work is done for an unauthenticated caller.
        """
        if self.secret is None:
            return
        given = token.encode("utf-8", "surrogatepass")
        if not hmac.compare_digest(ev_token(self.secret, ev_id).encode(), given):
            raise ClockError("UNAUTHENTICATED", f"EV {ev_id!r}: no such EV, or not its credential")

    def join(self, ev_id: str, bus_ids: list[int], token: str) -> tuple[int, ...]:
        """Admit `ev_id` at its stations `bus_ids`, or at the fleet's stations for EV K when it names none
        (ev_id "ev-K": home and office as `common.ev_world.drivers.assign_buses` gives them, so that an EV never
        needs the network to know where it charges). Returns the EV's stations. An EV's joins are
        rate-limited (`_admit`), after its credential is checked."""
        if not ev_id or len(ev_id) > 64 or not ev_id.isprintable():
            raise ClockError("INVALID_ARGUMENT", f"ev_id must be 1-64 printable characters, got {ev_id!r}")
        self.authenticate(ev_id, token)
        self._admit(ev_id)
        if not bus_ids:
            bus_ids = self.fleet_buses(ev_id)
        try:
            self.network.check_station_buses(np.asarray(bus_ids))
        except ValueError as exc:
            raise ClockError("INVALID_ARGUMENT", f"EV {ev_id!r}: {exc}") from None
        known = self.evs.get(ev_id)
        if known is not None:  # a restarted client rejoins
            known.bus_ids, known.absent, known.leaving, known.back_next_round = tuple(bus_ids), False, False, False
        else:
            self.evs[ev_id] = EVMember(ev_id, tuple(bus_ids))
            if self._members_open():
                self.members.append(ev_id)
        self._fleet_starting(ev_id)
        return self.evs[ev_id].bus_ids


    def _admit(self, ev_id: str) -> None:
        """Count a join of `ev_id` (authenticated: one who only claims the id cannot use up its joins)."""
        if not self.joins.take(ev_id):
            raise ClockError("RESOURCE_EXHAUSTED", f"EV {ev_id!r} joins too often: at most {JOIN_BURST_PER_EV} "
                             f"at once and {JOINS_PER_S_PER_EV:g} a second; try again in "
                             f"{self.joins.wait_s(ev_id):.1f} s")

    def open_stream(self, ev_id: str, token: str) -> None:
        """A broadcast stream of `ev_id` opens (Session, Subscribe): its credential first, then whether it
        joined, then the stream counts as one of its joins."""
        self._ev(ev_id, token)
        self._admit(ev_id)

    def fleet_buses(self, ev_id: str) -> list[int]:
        """EV K's (home, office) station buses in the fleet of `num_evs` EVs (ev_id "ev-K")."""
        m = re.fullmatch(r"ev-(\d{1,5})", ev_id)
        if m is None or int(m.group(1)) >= self.config.num_evs:
            raise ClockError("INVALID_ARGUMENT", f"EV {ev_id!r} names no station bus and is not ev-K of the fleet's "
                             f"EVs 0..{self.config.num_evs - 1}, so the grid cannot assign its stations")
        fleet = FleetConfig(num_evs=self.config.num_evs, case=self.config.case, fleet_seed=self.config.fleet_seed,
                            distinct_home_buses=self.config.distinct_home_buses)
        return ev_station_buses(self.network.station_bus_ids, fleet, int(m.group(1)))

    @property
    def connected(self) -> int:
        """EVs whose broadcast stream is open."""
        return len(self._listeners)

    def listen(self, ev_id: str, listener: Listener | None) -> None:
        """Where `ev_id`'s broadcasts go; None: its connection closed.

        A connection that closes in the middle of an episode, or between episodes without the EV
        having said it is leaving (`leave`), is a vanished client: it is absent (not waited for)
        until it submits or joins again, so it costs no deadline. One that said it is leaving and
        closes between episodes is a client at the end of its round (Flower starts a fresh process
        per round): the next episode waits for it.
        """
        if listener is not None:
            self._listeners[ev_id] = listener
            self._stream_opened(ev_id)
            return
        self._listeners.pop(ev_id, None)
        self._stream_closed(ev_id)
        self._disconnected(ev_id)

    def unlisten(self, ev_id: str, listener: Listener) -> None:
        """`listener`'s connection closed: `listen(ev_id, None)` if it is still the EV's, else nothing
        (a second stream of the EV took over, and its broadcasts go on)."""
        if self._listeners.get(ev_id) is listener:
            self.listen(ev_id, None)

    def _disconnected(self, ev_id: str) -> None:
        ev = self.evs.get(ev_id)
        if ev is None or self.episode < 0:
            return
        if self.slot < self.config.slots_per_episode or not ev.leaving:
            ev.absent = True
            ev.back_next_round = ev.back_next_round or ev.leaving
            self._maybe_close()
        ev.leaving = False

    def refused(self, ev_id: str) -> None:
        """A refusal ended the session of `ev_id` (authenticated): a refusal ends the EV's round
        (client.envs.remote_grid.REFUSALS), so the next round's first episode waits for its next ClientApp."""
        ev = self.evs.get(ev_id)
        if ev is not None:
            ev.back_next_round = True

    def leave(self, ev_id: str, token: str, *, authenticated: bool = False) -> None:
        """The EV ends its session by choice (its round is over): see `listen`."""
        ev = self._ev(ev_id, token) if not authenticated else self._known_ev(ev_id)
        ev.leaving = True

    def _known_ev(self, ev_id: str) -> EVMember:
        ev = self.evs.get(ev_id)
        if ev is None:
            raise ClockError("NOT_FOUND", f"unknown EV {ev_id!r}: call Join first")
        return ev

    def _ev(self, ev_id: str, token: str) -> EVMember:
        self.authenticate(ev_id, token)  # before the EV's existence is told
        return self._known_ev(ev_id)
