"""A late EV catches up instead of being refused (a part of grid.clock.GridClock).

A submission for a slot that closed without the EV (or from an EV that joined after the episode's
first slot, and so rides along idle) is dropped, the EV is sent the broadcasts of the slots it missed,
which count it idle, and it goes on at the open slot, which waits for it again. Its own record of the
missed slots then holds the power 0 the grid used (client.envs.fleet_env). The closed slots of the last
`episodes_per_round + 1` episodes are kept for this, so an EV catches up anywhere in its round.
"""

from __future__ import annotations

import logging

from grid.clock_state import ClockState, EVMember
from grid.errors import ClockError

log = logging.getLogger("fedv2g.grid")


class CatchUp(ClockState):
    """The closed slots kept for late EVs, what each EV's stream has had, and the catch-up itself."""

    def _start_catch_up(self) -> None:
        self._closed = {}
        self._heard_from = {}
        self._replayed = {}
        self._late = {}

    def _stream_opened(self, ev_id: str) -> None:
        self._heard_from[ev_id] = (self.episode, self.slot)  # every broadcast from here on reaches it
        self._replayed.pop(ev_id, None)

    def _stream_closed(self, ev_id: str) -> None:
        self._heard_from.pop(ev_id, None)
        self._replayed.pop(ev_id, None)

    def _keep_closed(self, episode: int) -> None:
        """A new episode opens: keep its closed slots, and those of the last `episodes_per_round` before it."""
        self._closed[episode] = []
        while len(self._closed) > self.config.round_length + 1:
            del self._closed[min(self._closed)]
        self._late = {key: n for key, n in self._late.items() if key[1] in self._closed}

    def _catch_up(self, ev: EVMember, episode: int, slot: int) -> bool:
        """Whether a submission from `slot` of `episode` is late: that slot closed without the EV, or the
        EV joined after the episode's first slot (it rides along idle). A late one is dropped; the EV's
        stream is sent the broadcasts of the closed slots from `slot` on that it has not had, and in the
        running episode it is no longer absent, so the open slot waits for it. A repeat of a slot that
        counted the EV, an episode no longer kept, or more late submissions than the episode has slots
        are refused."""
        running = episode == self.episode
        late = episode < self.episode or (running and (
            slot < self.slot or (ev.ev_id not in self.members and not self._members_open())))
        if not late:
            return False
        closed = self._closed.get(episode)
        if closed is None:
            raise ClockError("FAILED_PRECONDITION", f"episode {episode} is already over (the grid is at "
                             f"{self.episode}, and keeps the slots of its last {len(self._closed)} episodes)")
        if slot < len(closed) and ev.ev_id in closed[slot].counted_set:
            raise ClockError("ALREADY_EXISTS", f"EV {ev.ev_id!r} already submitted slot {slot} of episode {episode}: "
                             f"it closed with this EV's power counted (the grid is at slot {self.slot})")
        count = self._late.get((ev.ev_id, episode), 0) + 1
        if count > self.config.slots_per_episode:
            raise ClockError("RESOURCE_EXHAUSTED", f"EV {ev.ev_id!r}: {count} late submissions for episode "
                             f"{episode}, more than its {self.config.slots_per_episode} slots")
        self._late[(ev.ev_id, episode)] = count
        heard = self._heard_from.get(ev.ev_id)
        listener = self._listeners.get(ev.ev_id)
        replayed = self._replayed.setdefault(ev.ev_id, set())
        missed = [r for r in closed[slot:] if heard is not None and (r.episode, r.slot) < heard
                  and (r.episode, r.slot) not in replayed]
        if running:
            ev.absent = False
        if missed and listener is not None:
            listener(missed)
            replayed.update((r.episode, r.slot) for r in missed)  # each missed slot is sent once
        if closed[slot:] and (slot == 0 or ev.ev_id in closed[slot - 1].counted_set):  # a stretch starts
            log.info("EV %r is late: slots %d-%d of episode %d closed without it, counted idle; it goes on from "
                     "there", ev.ev_id, slot, closed[-1].slot, episode)
        return True

