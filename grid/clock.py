"""The grid's clock (`GridClock`): who is in an episode, the per-slot barrier, one solve per slot.

Transport-free (asyncio only), so that the gRPC service in grid.service stays a thin translation
and the rules are tested directly. Every rule an EV can break raises a `ClockError` whose `code`
is the gRPC status the service answers with; the clock itself is never left half-updated.

Slots of an episode close in order. A slot closes when every EV of the episode has submitted, or
at its deadline (grid.deadlines); an EV that did not report is counted idle (power 0) and named in the
broadcast. An EV that missed a deadline, or whose connection dropped, is "absent": later slots do not
wait for it until it submits or joins again, so a vanished client costs one deadline, never a stall. A
round's first episode (where every EV's ClientApp starts afresh) waits for EVs that have not joined yet
(a fleet still starting) and for EVs whose last round ended early (they left or were refused
mid-episode). A late EV catches up instead of being refused (grid.catch_up).

The clock's parts, each in its own module: who is in the fleet (grid.membership), the deadlines
(grid.deadlines), the late EV's catch-up (grid.catch_up), what a submission may be
(grid.submission_rules) and the per-slot barrier (grid.barrier); this module opens episodes and takes
submissions.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

from grid.barrier import Barrier
from grid.catch_up import CatchUp
from grid.clock_state import EVMember, OpenSlot
from grid.deadlines import Deadlines
from grid.errors import ClockError
from grid.membership import JOIN_BURST_PER_EV, JOINS_PER_S_PER_EV, Membership
from grid.physics.network import RadialNetwork
from grid.physics.power_change import PowerChange
from grid.rate_limit import TokenBuckets
from grid.restart_marker import record_episode
from grid.service_config import GridServiceConfig
from grid.submission_rules import SubmissionRules

log = logging.getLogger("fedv2g.grid")


class GridClock(Membership, Deadlines, CatchUp, SubmissionRules, Barrier):
    """The shared clock: episodes of `slots_per_episode` slots, closed one by one for everyone."""

    def __init__(self, network: RadialNetwork, config: GridServiceConfig, secret: bytes | None):
        self.network = network
        self.config = config
        self.secret = secret
        self.power = PowerChange(network, solver=config.solver)  # type: ignore[arg-type]
        self.evs = {}
        self.episode = -1
        self.members = []
        self.slot = 0
        self._slots = {}
        self._batched = {}
        self._listeners = {}
        self._deadline_task = None
        self.solve_ms = []
        self._episode_started = 0.0
        self._episode_idle = 0
        self._first_deadline_passed = False
        self._deadline_slot = 0
        self._joined_first_slot = set()
        self._starting_logged = 0.0
        self._start_catch_up()
        self.joins = TokenBuckets(JOIN_BURST_PER_EV, JOINS_PER_S_PER_EV)

    # ------------------------------------------------------------------ episodes and submissions
    def _open_episode(self, episode: int) -> None:
        if episode == self.episode:
            return
        if self.episode >= 0 and self.slot < self.config.slots_per_episode:
            raise ClockError(
                "FAILED_PRECONDITION",
                f"episode {episode} is in the future: episode {self.episode} is at slot {self.slot}",
            )
        # A grid that has run no episode yet starts at the first one named, within what the run allows
        # (`_check_first_episode`): a resumed run (the ServerApp continuing from its last round's
        # checkpoint) starts at that round's first episode, and the price day of an episode depends
        # on its number alone, so it gets the same days.
        if self.episode < 0:
            self._check_first_episode(episode)
        if self.episode >= 0 and episode != self.episode + 1:
            state = "already over" if episode < self.episode else "in the future"
            raise ClockError(
                "FAILED_PRECONDITION", f"episode {episode} is {state}: the grid is at episode {self.episode}"
            )
        self.episode = episode
        if self.config.episode_record is not None:
            record_episode(Path(self.config.episode_record), episode)
        # Absent EVs (disconnected, or late at a deadline) stay absent until they submit or join again,
        # but for those whose round ended early: a round's first episode waits for them.
        self.members = list(self.evs)
        if episode % self.config.round_length == 0:
            for ev in self.evs.values():
                if ev.back_next_round:
                    ev.absent = ev.back_next_round = False
        self.slot = 0
        self._slots = {}
        self._batched = {}
        self._episode_started = time.perf_counter()
        self._episode_idle = 0
        self._first_deadline_passed = False
        self._joined_first_slot = set()
        self._keep_closed(episode)


    def submit(self, ev_id: str, token: str, episode: int, actions: list[tuple[int, int, float]], *,
               authenticated: bool = False) -> int:
        """Accept one slot's action (per-slot mode) or all slots of an episode (episode batching).

        `authenticated`: the caller already checked `token` for `ev_id` (a session stream checks it
        once, on its first message), so only the EV's existence is checked here.
        """
        ev = self._ev(ev_id, token) if not authenticated else self._known_ev(ev_id)
        self.check_episode(episode, f"EV {ev_id!r}: ")
        if not actions:
            raise ClockError("INVALID_ARGUMENT", f"EV {ev_id!r}: a submission needs at least one action")
        for slot, bus, power in actions:
            self._check_action(ev, episode, slot, bus, power)
        self._check_wire(ev_id, len(actions))
        if self._catch_up(ev, episode, min(a[0] for a in actions)):
            return 0
        self._open_episode(episode)
        if ev_id not in self.members and self._members_open():
            self.members.append(ev_id)
        if len(actions) > 1:
            return self._submit_batch(ev, actions)
        slot, bus, power = actions[0]
        if slot > self.slot:
            raise ClockError(
                "FAILED_PRECONDITION", f"slot {slot} of episode {episode} is in the future (now at {self.slot})"
            )
        state = self._slots.setdefault(slot, OpenSlot())
        if ev_id in state.submissions:
            raise ClockError("ALREADY_EXISTS", f"EV {ev_id!r} already submitted slot {slot} of episode {episode}")
        state.submissions[ev_id] = (bus, power)
        ev.absent = False
        if state.opened_at is None:
            state.opened_at = time.perf_counter()
            self._arm_deadline(episode, slot)
        self._maybe_close()
        return 1


    def _submit_batch(self, ev: EVMember, actions: list[tuple[int, int, float]]) -> int:
        slots = sorted(a[0] for a in actions)
        if slots != list(range(self.config.slots_per_episode)):
            raise ClockError(
                "INVALID_ARGUMENT",
                f"EV {ev.ev_id!r}: an episode batch must hold every slot 0..{self.config.slots_per_episode - 1} once",
            )
        if self.slot > 0 or self._slots:
            raise ClockError("FAILED_PRECONDITION", f"episode {self.episode} already runs slot by slot")
        if ev.ev_id in self._batched:
            raise ClockError("ALREADY_EXISTS", f"EV {ev.ev_id!r} already submitted episode {self.episode}")
        self._batched[ev.ev_id] = {s: (b, p) for s, b, p in actions}
        ev.absent = False
        if len(self._batched) == 1:
            self._arm_deadline(self.episode, -1)
        self._maybe_close()
        return len(actions)

    def _members_open(self) -> bool:
        """Until an episode's first slot closes, EVs that join take part in it."""
        return self.episode >= 0 and self.slot == 0


