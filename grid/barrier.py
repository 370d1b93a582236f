"""The per-slot barrier (a part of grid.clock.GridClock): whether the open slot still waits for an EV,
and closing slots: the members' powers (idle ones at 0) solved in one batched call, in the EVs' own
order, and broadcast to every listening EV; one log line per episode with its idle EV-slots.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from grid.clock_state import ClockState, OpenSlot
from grid.membership import ev_order
from grid.slot_result import SlotResult

log = logging.getLogger("fedv2g.grid")


class Barrier(ClockState):
    """When the open slot closes, and what closing it does."""

    def _waiting_for(self, submitted: set[str]) -> list[str]:
        missing = [e for e in self.members if e not in submitted and not self.evs[e].absent]
        if self._awaits_fleet(self.members):
            missing.append(f"<{self.config.num_evs - len(self.members)} EVs not yet joined>")
        return missing


    def _maybe_close(self) -> None:
        if self.episode < 0:
            return
        if self._batched:
            if not self._waiting_for(set(self._batched)):
                self._close_batch()
            return
        state = self._slots.get(self.slot)
        if state is None or self._still_waiting(state):
            return
        if self._waiting_for(set(state.submissions)):  # an EV before `checked` came back without submitting
            state.checked = 0
            return
        self._close_slots([(self.slot, state.submissions)])

    def _still_waiting(self, state: OpenSlot) -> bool:
        """Whether the slot waits for a member, looking on from where the last look stopped: each
        submission then costs O(1) on average, not a scan of every member (1,000 EVs: 1,000 scans of
        1,000 per slot). Members only ever get added at the end; one before `checked` that comes
        back without submitting is what the full check before closing (`_waiting_for`) finds."""
        members, submitted = self.members, state.submissions
        i = state.checked
        while i < len(members):
            e = members[i]
            if e not in submitted and not self.evs[e].absent:
                break
            i += 1
        state.checked = i
        if i < len(members):
            return True
        return self._awaits_fleet(members)

    def _awaits_fleet(self, members: list[str]) -> bool:
        """Whether the episode's first slot still waits for EVs to join: at a round's first episode, where
        every EV's ClientApp starts and joins, until its deadline. Inside a round the fleet is the EVs this
        grid has: one that did not come for the round's first episode (its ClientApp died, or it had finished
        the round before this grid was started again, the rest replaying it) does not come for a later one,
        and one that joins late rides along and catches up."""
        return (self.slot == 0 and len(members) < self.config.num_evs and not self._first_deadline_passed
                and self.episode % self.config.round_length == 0)

    def _close_batch(self) -> None:
        n = self.config.slots_per_episode
        by_slot = [(s, {e: acts[s] for e, acts in self._batched.items()}) for s in range(n)]
        self._batched = {}
        self._close_slots(by_slot)

    def _close_slots(self, slots: list[tuple[int, dict[str, tuple[int, float]]]]) -> None:
        """Solve the given slots in one batched call and broadcast them."""
        # In the EVs' own order, not the order they joined in (which differs from run to run): the solve's
        # sums then add the same numbers in the same order, and a run's rewards repeat bit for bit.
        members = sorted(self.members, key=ev_order)
        home = {e: self.evs[e].bus_ids[0] for e in members}
        bus = np.array([[subs.get(e, (home[e], 0.0))[0] for e in members] for _, subs in slots])
        power = np.array([[subs.get(e, (home[e], 0.0))[1] for e in members] for _, subs in slots])
        t0 = time.perf_counter()
        res = self.power.evaluate(bus, power)  # every slot of the call in one batched solve
        results = []
        for s_idx, (slot, subs) in enumerate(slots):
            results.append(SlotResult(
                self.episode, slot, float(res.g_mw[s_idx]),
                {e: float(g) for e, g in zip(members, res.g_i_mw[s_idx], strict=True)},
                [e for e in members if e in subs], [e for e in members if e not in subs],
                float(res.v_min_pu[s_idx]), float(res.v_max_pu[s_idx]), bool(res.feasible[s_idx]),
            ))
        self.solve_ms.append((time.perf_counter() - t0) * 1e3 / len(slots))
        if self._deadline_task is not None:
            self._deadline_task.cancel()
            self._deadline_task = None
        self.slot = slots[-1][0] + 1
        self._closed[self.episode].extend(results)
        # Idle EV-slots of the fleet: the members that did not report and the EVs not in the episode at all
        # (joined late, or not yet), so that a late EV's slots count whichever way it missed them.
        fleet = max(self.config.num_evs, len(self.evs))
        self._episode_idle += sum(fleet - len(r.counted) for r in results)
        for listener in list(self._listeners.values()):
            listener(results)
        if self.slot >= self.config.slots_per_episode:
            took = time.perf_counter() - self._episode_started
            log.info("episode %d: %d EVs, %d slots in %.2f s, %d idle EV-slots of %d",  # one line per episode
                     self.episode, len(members), self.slot, took, self._episode_idle, fleet * self.slot)
