"""The clock's deadlines (a part of grid.clock.GridClock): a slot closes at its deadline, counted from
its first submission in the time the grid ran (`sleep_running`), with the EVs that did not report counted
idle and absent; an episode's first slot waits longer (`first_slot_deadline_s`), and each EV that joins
while it waits gives the rest a full first-slot deadline again (the fleet is still starting).
"""

from __future__ import annotations

import asyncio
import logging
import time

from grid.clock_state import ClockState

log = logging.getLogger("fedv2g.grid")
# A slot's deadline counts the time the grid runs, not the wall clock's: it sleeps in ticks, and a tick
# that ends STALL_S or more late (the process was stopped: SIGSTOP, a suspended container or VM; or its
# event loop was held) does not count. The EVs' submissions that reached the grid's sockets meanwhile
# are then read before the slot closes, instead of the deadline firing first on resuming and refusing
# them as stale. A wait of DEADLINE_TICK_S costs one wake-up, and only while a slot waits for a late EV.
DEADLINE_TICK_S = 0.5
STALL_S = 1.0
# How often the grid says, while an episode's first slot waits for EVs still joining, how many are in.
STARTING_LOG_S = 15.0


async def sleep_running(delay: float) -> None:
    """Sleep until `delay` seconds of this process's running time have passed (a stall is logged);
    after a stall at least min(delay, STALL_S) is left to wait."""
    loop = asyncio.get_running_loop()
    left = delay
    while left > 0:
        step = min(left, DEADLINE_TICK_S)
        start = loop.time()
        await asyncio.sleep(step)
        late = loop.time() - start - step
        if late >= STALL_S:
            log.warning("the grid did not run for %.1f s: the open slot's deadline does not count it", late)
            left = max(left, min(delay, STALL_S))
        else:
            left -= step



class Deadlines(ClockState):
    """When a slot stops waiting (grid.clock.GridClock)."""

    def _fleet_starting(self, ev_id: str) -> None:
        """An EV joined while its episode's first slot waits: the fleet is still starting (processes
        importing torch take turns on the cores), so the rest get a full first-slot deadline again, once
        per EV and episode (a vanished EV then costs one deadline after the last arrival)."""
        if (self.episode < 0 or self.slot != 0 or self._first_deadline_passed or self._deadline_task is None
                or ev_id in self._joined_first_slot or ev_id not in self.members):
            return
        self._joined_first_slot.add(ev_id)
        self._arm_deadline(self.episode, self._deadline_slot)
        now = time.perf_counter()
        if now - self._starting_logged >= STARTING_LOG_S:
            self._starting_logged = now
            log.info("episode %d: %d of %d EVs joined; its first slot waits for the rest (the fleet is still "
                     "starting), %.0f s after the last to join at most", self.episode, len(self.members),
                     self.config.num_evs, self.config.first_slot_deadline_s)

    def _arm_deadline(self, episode: int, slot: int) -> None:
        first = slot <= 0
        delay = self.config.first_slot_deadline_s if first else self.config.slot_deadline_s
        self._deadline_slot = slot
        if self._deadline_task is not None:
            self._deadline_task.cancel()
        self._deadline_task = asyncio.get_running_loop().create_task(self._deadline(episode, slot, delay))

    async def _deadline(self, episode: int, slot: int, delay: float) -> None:
        await sleep_running(delay)
        if episode != self.episode:
            return
        if slot <= 0 and self._awaits_fleet(self.members):
            log.warning("episode %d: its first slot closes at its deadline with %d of %d EVs joined; the rest "
                        "catch up idle when they come", episode, len(self.members), self.config.num_evs)
        self._first_deadline_passed = True
        if slot == -1 and self._batched:
            for e in self._waiting_for(set(self._batched)):
                self.evs[e].absent = True
        elif slot == self.slot and slot in self._slots:
            for e in self._waiting_for(set(self._slots[slot].submissions)):
                self.evs[e].absent = True  # missed a deadline: later slots do not wait for it
        self._maybe_close()

