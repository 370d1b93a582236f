"""The grid's world clock: who is in an episode, the per-slot barrier, one solve per slot.

Transport-free (asyncio only), so that the gRPC service in grid.service stays a thin translation
and the rules are tested directly. Every rule an EV can break raises a `WorldError` whose `code`
is the gRPC status the service answers with; the world itself is never left half-updated.

Slots of an episode close in order. A slot closes when every EV of the episode has submitted, or
at its deadline (counted from the first submission of the slot, in the time the grid ran:
`sleep_running`); an EV that did not report is counted idle (power 0) and named in the broadcast.
An EV that missed a deadline, or whose connection dropped, is "absent": later slots do not wait for
it until it submits or joins again, so a vanished client costs one deadline, never a stall. A round's
first episode (where every EV's ClientApp starts afresh) waits for EVs that have not joined yet (a
fleet still starting) and for EVs whose last round ended early (they left or were refused mid-episode),
and each EV that joins while it waits gives the rest a full first-slot deadline again.

A late EV catches up instead of being refused: a submission for a slot that closed without it (or
an EV that joined after the episode's first slot, and so rides along idle) is dropped, the EV is
sent the broadcasts of the slots it missed, which count it idle, and it goes on at the open slot,
which waits for it again. Its own record of the missed slots then holds the power 0 the grid used
(client.envs.fleet_env). The closed slots of the last `episodes_per_round + 1` episodes are kept
for this, so an EV catches up anywhere in its round.
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import logging
import math
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from common.drivers import ev_station_buses
from common.ev_config import BatteryConfig, FleetConfig
from common.ev_model import power_limits_mw
from common.run_spec import RunSpec
from grid.physics.network import RadialNetwork
from grid.physics.power_change import PowerChange
from grid.rate_limit import TokenBuckets


def _battery_limits_mw(b: BatteryConfig) -> tuple[float, float]:
    return power_limits_mw(b.a_min, b.a_max, b.capacity_mwh, b.eta_c, b.eta_d)


# The run settings the grid shares: their defaults are the run spec's.
_RUN = RunSpec.model_fields


class GridServiceConfig(BaseModel):
    """How the grid service runs the world; every field has a default for a local run."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    case: str = Field("case74ds", description="MATPOWER case of the feeder")
    solver: str = Field("sweep", pattern="^(sweep|ipopt)$", description="sweep (fast, exact) or ipopt (the OPF)")
    n_evs: int = Field(_RUN["num_evs"].default, ge=1, le=10_000,
                       description="EVs of each episode: an episode starts when all joined")
    slots_per_episode: int = Field(24, ge=1, le=24 * 31, description="hourly slots per episode (24: one day)")
    slot_deadline_s: float = Field(_RUN["slot_deadline_s"].default, gt=0, le=3600,
                                   description="how long a slot waits for missing EVs")
    first_slot_deadline_s: float = Field(
        _RUN["first_slot_deadline_s"].default, gt=0, le=3600,
        description="deadline of an episode's first slot, which also waits for all n_evs to join: "
        "clients may still be starting (importing torch)",
    )
    ev_power_min_mw: float = Field(
        default_factory=lambda: _battery_limits_mw(BatteryConfig())[0], le=0,
        description="least power an EV may submit (eq. (8), V2G bound): -a_v2g C eta_d; default: the default battery's",
    )
    ev_power_max_mw: float = Field(
        default_factory=lambda: _battery_limits_mw(BatteryConfig())[1], ge=0,
        description="most power an EV may submit (eq. (8), G2V bound): a_g2v C / eta_c; default: the default battery's",
    )
    wire: Literal["slots", "batch"] = Field(
        "slots", description="how an episode is submitted, the grid's setting, never the first submitter's: "
        "'slots', one slot at a time; 'batch', all its slots in one submission solved at once")
    world_seed: int = Field(_RUN["seed"].default, ge=0,
                            description="seeds the choice of price days, shared with the EVs")
    fleet_seed: int = Field(_RUN["fleet_seed"].default,
                            description="the EVs' FleetConfig.fleet_seed: which stations EV K is given at Join")
    run_episodes: int | None = Field(
        None, ge=1, description="episodes of the run (rounds x episodes per round): no EV may name one beyond; "
        "None: a grid of no particular run, any episode")
    episodes_per_round: int = Field(1, ge=1, description="a resumed run starts at a multiple of this")
    resumed: bool = Field(False, description="False: the run starts at episode 0, so a fresh grid opens there and "
                          "nowhere else; True: at the first episode of any round (a resumed run's)")
    first_episode: int | None = Field(None, ge=0, description="a restarted grid opens this episode first (the first "
                                      "of the round its restart marker recorded) or the next round's first; None: as "
                                      "`resumed` says")
    episode_record: str | None = Field(None, description="a file where the grid records each episode it opens (its "
                                       "restart marker), so that a grid started again knows where the fleet was")
    distinct_home_buses: bool = Field(True, description="the EVs' FleetConfig.distinct_home_buses")

    @model_validator(mode="after")
    def _limits(self) -> GridServiceConfig:
        if self.ev_power_min_mw >= self.ev_power_max_mw:
            raise ValueError(f"ev_power_min_mw {self.ev_power_min_mw} must be below ev_power_max_mw")
        return self


def record_episode(path: Path, episode: int) -> None:
    """Write `episode` into `path` whole (another name, then renamed): a kill leaves the old record or the new."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(f"{episode}\n")
    os.replace(tmp, path)


def recorded_episode(path: Path) -> int | None:
    """The episode a restart marker records; None for a marker that records none (a grid that died
    before it opened an episode) or holds something else."""
    text = path.read_text().strip() if path.exists() else ""
    return int(text) if text.isdigit() else None


class WorldError(Exception):
    """A request the world refuses; `code` names the gRPC status (grpc.StatusCode member name)."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code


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


@dataclass
class SlotResult:
    episode: int
    slot: int
    g_mw: float
    g_i_mw: dict[str, float]
    counted: list[str]
    idle: list[str]
    v_min_pu: float
    v_max_pu: float
    feasible: bool

    def __post_init__(self) -> None:
        self.counted_set = frozenset(self.counted)  # an EV's "was I counted" in O(1)


@dataclass
class _Slot:
    submissions: dict[str, tuple[int, float]] = field(default_factory=dict)  # ev -> (bus, MW)
    opened_at: float | None = None
    # members[:checked] had submitted or were absent when last looked at (GridWorld._still_waiting)
    checked: int = 0


@dataclass
class _EV:
    ev_id: str
    bus_ids: tuple[int, ...]
    absent: bool = False
    leaving: bool = False  # said it ends its session by choice (Submission.leaving)
    # ended its round in the middle of an episode (it left, or was refused): absent for the rest of this
    # round, waited for again at the next round's first episode, where its next ClientApp joins
    back_next_round: bool = False


Listener = Callable[[list[SlotResult]], None]
log = logging.getLogger("fedv2g.grid")
# Joins of one EV (its credential's holder): a client process takes two when it starts or reconnects
# (Join, then its Session or Subscribe stream), so 16 at once are 8 restarts back to back, and 2 a
# second one restart each second, sustained. A loop that joins as fast as it can gets this far, no further.
JOIN_BURST_PER_EV = 16
JOINS_PER_S_PER_EV = 2.0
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


class GridWorld:
    """The shared clock: episodes of `slots_per_episode` slots, closed one by one for everyone."""

    def __init__(self, network: RadialNetwork, config: GridServiceConfig, secret: bytes | None):
        self.network = network
        self.config = config
        self.secret = secret
        self.power = PowerChange(network, solver=config.solver)  # type: ignore[arg-type]
        self.evs: dict[str, _EV] = {}
        self.episode = -1  # the episode now running; -1 before the first
        self.members: list[str] = []  # EVs of the running episode, in join order
        self.slot = 0  # the first slot of the running episode not yet closed
        self._slots: dict[int, _Slot] = {}
        self._batched: dict[str, dict[int, tuple[int, float]]] = {}
        self._listeners: dict[str, Listener] = {}
        self._deadline_task: asyncio.Task[None] | None = None
        self.solve_ms: list[float] = []
        self._episode_started = 0.0
        self._episode_idle = 0
        self._first_deadline_passed = False
        self._deadline_slot = 0  # the slot the armed deadline closes (-1: an episode batch)
        self._joined_first_slot: set[str] = set()  # EVs whose join gave the first slot a fresh deadline
        self._starting_logged = 0.0
        # Catching up (the module's docstring): each kept episode's closed slots in slot order; for each
        # listening EV, the (episode, slot) from which its stream got every broadcast; late submissions
        # per EV and episode of the slots they are for (at most one per slot: a loop of them is refused;
        # an EV that missed a whole episode makes as many for it while the next one runs).
        self._closed: dict[int, list[SlotResult]] = {}
        self._heard_from: dict[str, tuple[int, int]] = {}
        self._replayed: dict[str, set[tuple[int, int]]] = {}  # of them, sent to its stream since it opened
        self._late: dict[tuple[str, int], int] = {}
        self.joins = TokenBuckets(JOIN_BURST_PER_EV, JOINS_PER_S_PER_EV)

    # ------------------------------------------------------------------ membership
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
            raise WorldError("UNAUTHENTICATED", f"EV {ev_id!r}: no such EV, or not its credential")

    def join(self, ev_id: str, bus_ids: list[int], token: str) -> tuple[int, ...]:
        """Admit `ev_id` at its stations `bus_ids`, or at the fleet's stations for EV K when it names none
        (ev_id "ev-K": home and office as `common.drivers.assign_buses` gives them, so that an EV never
        needs the network to know where it charges). Returns the EV's stations. An EV's joins are
        rate-limited (`_admit`), after its credential is checked."""
        if not ev_id or len(ev_id) > 64 or not ev_id.isprintable():
            raise WorldError("INVALID_ARGUMENT", f"ev_id must be 1-64 printable characters, got {ev_id!r}")
        self.authenticate(ev_id, token)
        self._admit(ev_id)
        if not bus_ids:
            bus_ids = self.fleet_buses(ev_id)
        try:
            self.network.check_station_buses(np.asarray(bus_ids))
        except ValueError as exc:
            raise WorldError("INVALID_ARGUMENT", f"EV {ev_id!r}: {exc}") from None
        known = self.evs.get(ev_id)
        if known is not None:  # a restarted client rejoins
            known.bus_ids, known.absent, known.leaving, known.back_next_round = tuple(bus_ids), False, False, False
        else:
            self.evs[ev_id] = _EV(ev_id, tuple(bus_ids))
            if self._members_open():
                self.members.append(ev_id)
        self._fleet_starting(ev_id)
        return self.evs[ev_id].bus_ids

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
                     self.config.n_evs, self.config.first_slot_deadline_s)

    def _admit(self, ev_id: str) -> None:
        """Count a join of `ev_id` (authenticated: one who only claims the id cannot use up its joins)."""
        if not self.joins.take(ev_id):
            raise WorldError("RESOURCE_EXHAUSTED", f"EV {ev_id!r} joins too often: at most {JOIN_BURST_PER_EV} "
                             f"at once and {JOINS_PER_S_PER_EV:g} a second; try again in "
                             f"{self.joins.wait_s(ev_id):.1f} s")

    def open_stream(self, ev_id: str, token: str) -> None:
        """A broadcast stream of `ev_id` opens (Session, Subscribe): its credential first, then whether it
        joined, then the stream counts as one of its joins."""
        self._ev(ev_id, token)
        self._admit(ev_id)

    def fleet_buses(self, ev_id: str) -> list[int]:
        """EV K's (home, office) station buses in the fleet of `n_evs` EVs (ev_id "ev-K")."""
        m = re.fullmatch(r"ev-(\d{1,5})", ev_id)
        if m is None or int(m.group(1)) >= self.config.n_evs:
            raise WorldError("INVALID_ARGUMENT", f"EV {ev_id!r} names no station bus and is not ev-K of the fleet's "
                             f"EVs 0..{self.config.n_evs - 1}, so the grid cannot assign its stations")
        fleet = FleetConfig(n_evs=self.config.n_evs, case=self.config.case, fleet_seed=self.config.fleet_seed,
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
            self._heard_from[ev_id] = (self.episode, self.slot)  # every broadcast from here on reaches it
            self._replayed.pop(ev_id, None)
            return
        self._listeners.pop(ev_id, None)
        self._heard_from.pop(ev_id, None)
        self._replayed.pop(ev_id, None)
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

    # ------------------------------------------------------------------ submissions
    def _known_ev(self, ev_id: str) -> _EV:
        ev = self.evs.get(ev_id)
        if ev is None:
            raise WorldError("NOT_FOUND", f"unknown EV {ev_id!r}: call Join first")
        return ev

    def _ev(self, ev_id: str, token: str) -> _EV:
        self.authenticate(ev_id, token)  # before the EV's existence is told
        return self._known_ev(ev_id)

    def _check_action(self, ev: _EV, episode: int, slot: int, bus: int, power: float) -> None:
        cfg = self.config
        if not math.isfinite(power):
            raise WorldError("INVALID_ARGUMENT", f"EV {ev.ev_id!r} slot {slot}: power_mw is {power}; must be finite")
        if not cfg.ev_power_min_mw - 1e-12 <= power <= cfg.ev_power_max_mw + 1e-12:
            raise WorldError(
                "INVALID_ARGUMENT",
                f"EV {ev.ev_id!r} slot {slot}: power_mw {power} outside "
                f"[{cfg.ev_power_min_mw:.6g}, {cfg.ev_power_max_mw:.6g}] MW (eq. (8))",
            )
        if bus not in ev.bus_ids:
            raise WorldError(
                "PERMISSION_DENIED",
                f"EV {ev.ev_id!r} slot {slot}: bus {bus} is not one of its stations {list(ev.bus_ids)}",
            )
        if not 0 <= slot < cfg.slots_per_episode:
            raise WorldError(
                "OUT_OF_RANGE", f"slot {slot} outside the episode's slots 0..{cfg.slots_per_episode - 1}"
            )

    def _open_episode(self, episode: int) -> None:
        if episode == self.episode:
            return
        if self.episode >= 0 and self.slot < self.config.slots_per_episode:
            raise WorldError(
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
            raise WorldError(
                "FAILED_PRECONDITION", f"episode {episode} is {state}: the grid is at episode {self.episode}"
            )
        self.episode = episode
        if self.config.episode_record is not None:
            record_episode(Path(self.config.episode_record), episode)
        # Absent EVs (disconnected, or late at a deadline) stay absent until they submit or join again,
        # but for those whose round ended early: a round's first episode waits for them.
        self.members = list(self.evs)
        if episode % self.config.episodes_per_round == 0:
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
        self._closed[episode] = []
        while len(self._closed) > self.config.episodes_per_round + 1:
            del self._closed[min(self._closed)]
        self._late = {key: n for key, n in self._late.items() if key[1] in self._closed}

    def _check_first_episode(self, episode: int) -> None:
        """One EV must not move the world's clock where the run never goes (2**62: every other EV's
        episode would then be over): a run that is not resumed starts at 0, a resumed one at a round's
        first episode."""
        cfg = self.config
        # A restarted grid: the fleet replays the round it was in, or, if that round had just ended,
        # goes on with the next one; it cannot be anywhere else.
        if cfg.first_episode is not None and episode not in (cfg.first_episode,
                                                             cfg.first_episode + cfg.episodes_per_round):
            raise WorldError("FAILED_PRECONDITION", f"episode {episode}: this grid was started again and opens "
                             f"episode {cfg.first_episode} (the first of the round its restart marker recorded) or "
                             f"{cfg.first_episode + cfg.episodes_per_round} (the next round's) first")
        if cfg.first_episode is None and not cfg.resumed and episode != 0:
            raise WorldError("FAILED_PRECONDITION", f"episode {episode}: this run starts at episode 0")
        if episode % cfg.episodes_per_round:
            raise WorldError("FAILED_PRECONDITION", f"episode {episode}: a run resumes at a round's first episode "
                             f"(a multiple of {cfg.episodes_per_round})")

    def check_episode(self, episode: int, who: str = "") -> None:
        """An episode of the run: >= 0 and, for a grid given the run config, within the run's episodes
        (a submission's check, and the public Episode RPC's, so that asking costs nothing beyond them)."""
        if episode < 0:
            raise WorldError("INVALID_ARGUMENT", f"{who}episode must be >= 0, got {episode}")
        if self.config.run_episodes is not None and episode >= self.config.run_episodes:
            raise WorldError("INVALID_ARGUMENT", f"{who}episode {episode} is beyond the run's episodes "
                             f"0..{self.config.run_episodes - 1}")

    def submit(self, ev_id: str, token: str, episode: int, actions: list[tuple[int, int, float]], *,
               authenticated: bool = False) -> int:
        """Accept one slot's action (per-slot mode) or all slots of an episode (episode batching).

        `authenticated`: the caller already checked `token` for `ev_id` (a session stream checks it
        once, on its first message), so only the EV's existence is checked here.
        """
        ev = self._ev(ev_id, token) if not authenticated else self._known_ev(ev_id)
        self.check_episode(episode, f"EV {ev_id!r}: ")
        if not actions:
            raise WorldError("INVALID_ARGUMENT", f"EV {ev_id!r}: a submission needs at least one action")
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
            raise WorldError(
                "FAILED_PRECONDITION", f"slot {slot} of episode {episode} is in the future (now at {self.slot})"
            )
        state = self._slots.setdefault(slot, _Slot())
        if ev_id in state.submissions:
            raise WorldError("ALREADY_EXISTS", f"EV {ev_id!r} already submitted slot {slot} of episode {episode}")
        state.submissions[ev_id] = (bus, power)
        ev.absent = False
        if state.opened_at is None:
            state.opened_at = time.perf_counter()
            self._arm_deadline(episode, slot)
        self._maybe_close()
        return 1

    def _catch_up(self, ev: _EV, episode: int, slot: int) -> bool:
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
            raise WorldError("FAILED_PRECONDITION", f"episode {episode} is already over (the grid is at "
                             f"{self.episode}, and keeps the slots of its last {len(self._closed)} episodes)")
        if slot < len(closed) and ev.ev_id in closed[slot].counted_set:
            raise WorldError("ALREADY_EXISTS", f"EV {ev.ev_id!r} already submitted slot {slot} of episode {episode}: "
                             f"it closed with this EV's power counted (the grid is at slot {self.slot})")
        count = self._late.get((ev.ev_id, episode), 0) + 1
        if count > self.config.slots_per_episode:
            raise WorldError("RESOURCE_EXHAUSTED", f"EV {ev.ev_id!r}: {count} late submissions for episode "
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

    def _check_wire(self, ev_id: str, n_actions: int) -> None:
        """A submission of the grid's wire only: a per-slot submission in a batched episode would re-arm
        the batch's deadline as a slot's, and a batch in a per-slot episode would skip its barrier."""
        batch = self.config.wire == "batch"
        if batch and n_actions != self.config.slots_per_episode:
            raise WorldError("FAILED_PRECONDITION", f"EV {ev_id!r}: this grid's wire is 'batch': submit an episode's "
                             f"{self.config.slots_per_episode} slots in one submission, not {n_actions}")
        if not batch and n_actions > 1:
            raise WorldError("FAILED_PRECONDITION", f"EV {ev_id!r}: this grid's wire is 'slots': submit one slot at a "
                             f"time, not {n_actions} in one submission")

    def _submit_batch(self, ev: _EV, actions: list[tuple[int, int, float]]) -> int:
        slots = sorted(a[0] for a in actions)
        if slots != list(range(self.config.slots_per_episode)):
            raise WorldError(
                "INVALID_ARGUMENT",
                f"EV {ev.ev_id!r}: an episode batch must hold every slot 0..{self.config.slots_per_episode - 1} once",
            )
        if self.slot > 0 or self._slots:
            raise WorldError("FAILED_PRECONDITION", f"episode {self.episode} already runs slot by slot")
        if ev.ev_id in self._batched:
            raise WorldError("ALREADY_EXISTS", f"EV {ev.ev_id!r} already submitted episode {self.episode}")
        self._batched[ev.ev_id] = {s: (b, p) for s, b, p in actions}
        ev.absent = False
        if len(self._batched) == 1:
            self._arm_deadline(self.episode, -1)
        self._maybe_close()
        return len(actions)

    def _members_open(self) -> bool:
        """Until an episode's first slot closes, EVs that join take part in it."""
        return self.episode >= 0 and self.slot == 0

    # ------------------------------------------------------------------ closing slots
    def _waiting_for(self, submitted: set[str]) -> list[str]:
        missing = [e for e in self.members if e not in submitted and not self.evs[e].absent]
        if self._awaits_fleet(self.members):
            missing.append(f"<{self.config.n_evs - len(self.members)} EVs not yet joined>")
        return missing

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
                        "catch up idle when they come", episode, len(self.members), self.config.n_evs)
        self._first_deadline_passed = True
        if slot == -1 and self._batched:
            for e in self._waiting_for(set(self._batched)):
                self.evs[e].absent = True
        elif slot == self.slot and slot in self._slots:
            for e in self._waiting_for(set(self._slots[slot].submissions)):
                self.evs[e].absent = True  # missed a deadline: later slots do not wait for it
        self._maybe_close()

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

    def _still_waiting(self, state: _Slot) -> bool:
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
        return (self.slot == 0 and len(members) < self.config.n_evs and not self._first_deadline_passed
                and self.episode % self.config.episodes_per_round == 0)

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
        fleet = max(self.config.n_evs, len(self.evs))
        self._episode_idle += sum(fleet - len(r.counted) for r in results)
        for listener in list(self._listeners.values()):
            listener(results)
        if self.slot >= self.config.slots_per_episode:
            took = time.perf_counter() - self._episode_started
            log.info("episode %d: %d EVs, %d slots in %.2f s, %d idle EV-slots of %d",  # one line per episode
                     self.episode, len(members), self.slot, took, self._episode_idle, fleet * self.slot)
