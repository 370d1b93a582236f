"""What the grid's clock holds (`ClockState`), declared once for all of its parts.

`grid.clock.GridClock` is made of parts, each in a module of its own (grid.membership, grid.deadlines,
grid.catch_up, grid.submission_rules, grid.barrier). They share one object's state: each part inherits
`ClockState`, which names every attribute with its type and meaning, and the methods one part calls in
another. `GridClock.__init__` sets the attributes; the catch-up sets its own (`CatchUp._start_catch_up`).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from grid.physics.network import RadialNetwork
    from grid.physics.power_change import PowerChange
    from grid.rate_limit import TokenBuckets
    from grid.service_config import GridServiceConfig
    from grid.slot_result import Listener, SlotResult


@dataclass
class EVMember:
    """What the clock knows of one EV."""

    ev_id: str
    bus_ids: tuple[int, ...]
    absent: bool = False
    leaving: bool = False  # said it ends its session by choice (Submission.leaving)
    # ended its round in the middle of an episode (it left, or was refused): absent for the rest of this
    # round, waited for again at the next round's first episode, where its next ClientApp joins
    back_next_round: bool = False


@dataclass
class OpenSlot:
    """A slot not yet closed: what was submitted for it, and since when."""

    submissions: dict[str, tuple[int, float]] = field(default_factory=dict)  # ev -> (bus, MW)
    opened_at: float | None = None
    # members[:checked] had submitted or were absent when last looked at (Barrier._still_waiting)
    checked: int = 0


class ClockState:
    """The state every part of the clock reads and writes."""

    # --- the network, the run's settings, the credentials
    network: RadialNetwork
    config: GridServiceConfig
    secret: bytes | None  # None: an open grid
    power: PowerChange  # the slot's solve: g_t and each EV's g_i,t
    # --- who is in the fleet (grid.membership)
    evs: dict[str, EVMember]  # every EV that joined, by id
    members: list[str]  # EVs of the running episode, in join order
    joins: TokenBuckets  # joins per EV credential
    _listeners: dict[str, Listener]  # each EV's open stream of broadcasts
    # --- where the clock is
    episode: int  # the episode now running; -1 before the first
    slot: int  # the first slot of the running episode not yet closed
    _slots: dict[int, OpenSlot]  # the running episode's slots not yet closed, by slot
    _batched: dict[str, dict[int, tuple[int, float]]]  # an episode batch's submissions: ev -> slot -> (bus, MW)
    _episode_started: float
    _episode_idle: int  # idle EV-slots of the running episode
    solve_ms: list[float]  # each solve's time per slot
    # --- the deadlines (grid.deadlines)
    _deadline_task: asyncio.Task[None] | None
    _deadline_slot: int  # the slot the armed deadline closes (-1: an episode batch)
    _first_deadline_passed: bool
    _joined_first_slot: set[str]  # EVs whose join gave the first slot a fresh deadline
    _starting_logged: float
    # --- the catch-up (grid.catch_up): each kept episode's closed slots in slot order; for each listening EV,
    # the (episode, slot) from which its stream got every broadcast, and which of them were sent to its stream
    # since it opened; late submissions per EV and episode of the slots they are for (at most one per slot: a
    # loop of them is refused; an EV that missed a whole episode makes as many for it while the next one runs).
    _closed: dict[int, list[SlotResult]]
    _heard_from: dict[str, tuple[int, int]]
    _replayed: dict[str, set[tuple[int, int]]]
    _late: dict[tuple[str, int], int]

    if TYPE_CHECKING:  # what one part calls in another: the part named defines it
        def _members_open(self) -> bool: ...  # grid.clock
        def _fleet_starting(self, ev_id: str) -> None: ...  # grid.deadlines
        def _stream_opened(self, ev_id: str) -> None: ...  # grid.catch_up
        def _stream_closed(self, ev_id: str) -> None: ...  # grid.catch_up
        def _awaits_fleet(self, members: list[str]) -> bool: ...  # grid.barrier
        def _waiting_for(self, submitted: set[str]) -> list[str]: ...  # grid.barrier
        def _maybe_close(self) -> None: ...  # grid.barrier
