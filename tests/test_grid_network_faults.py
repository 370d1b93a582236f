"""Two EV processes (real RemoteGridLinks) and a grid service process when the grid freezes or one
EV's network is cut without a FIN, mid-episode (real signals, a real TCP forwarder in between).

Every wait here is bounded: the EVs' own deadlines end them, and the test gives up on an EV after
a stated time, well past the figure it promises (2 shared cores, other suites running beside).
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from service_helpers import SECRET, ev_events, ev_finished, grid_service, start_ev, tcp_proxy, wait_until

from fedv2g.loopback_launcher import ProcessGroup

pytestmark = pytest.mark.slow

SLOTS = 24
FREEZE_S = 10.0


@contextlib.contextmanager
def two_ev_grid(tmp_path: Path, deadline_s: float) -> Iterator[tuple[str, object, ProcessGroup]]:
    """A grid of 2 EVs (slot deadline `deadline_s`; the first slot waits up to 60 s for both EVs to
    start) and a process group for the EVs, stopped afterwards: (target, grid process, group)."""
    with grid_service(tmp_path, "--num-evs", "2", "--slots", str(SLOTS), "--slot-deadline-s", str(deadline_s),
                      "--first-slot-deadline-s", "60", "--price-source", "synthetic", secret=SECRET) as (target, proc):
        group = ProcessGroup(tmp_path / "evs")
        try:
            yield target, proc, group
        finally:
            group.stop()


def slots_done(log: Path) -> int:
    return sum("slot" in e for e in ev_events(log))


def test_a_grid_frozen_for_10_s_mid_episode_loses_no_ev(tmp_path):
    """SIGSTOP the grid for 10 s while the fast EV waits on a slot the slow one has not yet sent: once
    the grid runs again both EVs finish the episode, every slot counted for both. The slow EV's
    submission reached the grid's socket during the freeze, after the slot's 3 s deadline had passed
    on the clock; it must still count, not be refused as stale."""
    with two_ev_grid(tmp_path, deadline_s=3.0) as (target, grid, group):
        fast = start_ev(group, target, "ev-0")
        slow = start_ev(group, target, "ev-1", pause_s=0.3)
        wait_until(lambda: min(slots_done(fast), slots_done(slow)) >= 4, "both EVs are mid-episode", timeout_s=90)
        os.kill(grid.pid, signal.SIGSTOP)
        try:
            time.sleep(FREEZE_S)
        finally:
            os.kill(grid.pid, signal.SIGCONT)
        resumed = time.monotonic()
        wait_until(lambda: ev_finished(fast) and ev_finished(slow), "both EVs end their episode", timeout_s=90)
        for log in (fast, slow):
            events = ev_events(log)
            assert events[-1] == {"done": SLOTS, "at": events[-1]["at"]}, events[-3:]
            assert [e["slot"] for e in events[:-1]] == list(range(SLOTS))
            assert all(e["idle"] == [] for e in events[:-1]), [e for e in events if e.get("idle")]
        # the slow EV's 0.3 s pauses make up the rest of the episode; 60 s is a bound, not a figure
        assert ev_events(slow)[-1]["at"] - resumed < 60


def test_an_ev_whose_network_is_cut_without_a_fin_notices_and_the_other_finishes(tmp_path):
    """ev-1 reaches the grid through a TCP forwarder that is frozen (SIGSTOP) mid-episode: its sockets
    stay open and carry nothing, as a network that drops every packet. ev-0 gets its slot at the
    grid's 2 s deadline, ev-1 counted idle, and finishes its episode alone. ev-1, whose read deadline
    (300 s of margin) would let it wait 5 minutes, is told GridUnavailableError by its keepalive
    pings (a ping every 15 s unanswered for 20 s: within 35 s), and the grid's own pings close ev-1's
    side of the grid (its broadcast stream) within 40 s."""
    from client.envs.remote_grid import KEEPALIVE_TIME_MS, KEEPALIVE_TIMEOUT_MS
    from grid.bootstrap import SERVER_KEEPALIVE_TIME_MS, SERVER_KEEPALIVE_TIMEOUT_MS

    deadline_s = 2.0
    keepalive_s = (KEEPALIVE_TIME_MS + KEEPALIVE_TIMEOUT_MS) / 1000
    grid_keepalive_s = (SERVER_KEEPALIVE_TIME_MS + SERVER_KEEPALIVE_TIMEOUT_MS) / 1000
    with two_ev_grid(tmp_path, deadline_s=deadline_s) as (target, _, group), tcp_proxy(group, target) as (via, proxy):
        direct = start_ev(group, target, "ev-0", pause_s=0.2)
        cut = start_ev(group, via, "ev-1", pause_s=0.2, read_margin_s=300.0)
        wait_until(lambda: min(slots_done(direct), slots_done(cut)) >= 4, "both EVs are mid-episode", timeout_s=90)
        os.kill(proxy.pid, signal.SIGSTOP)
        cut_at = time.monotonic()
        wait_until(lambda: ev_finished(direct), "ev-0 ends its episode", timeout_s=60)
        wait_until(lambda: ev_finished(cut), "ev-1 notices the cut", timeout_s=keepalive_s + 30)
        noticed = ev_events(cut)[-1]
        # ev-0's stream ended when it left; ev-1's stays open on the grid's side until the grid's pings go unanswered
        wait_until(lambda: health(target).streams == 0, "the grid closes ev-1's stream",
                   timeout_s=grid_keepalive_s + 30 - (time.monotonic() - cut_at))
        closed_after = time.monotonic() - cut_at

    events = ev_events(direct)
    assert events[-1]["done"] == SLOTS and [e["slot"] for e in events[:-1]] == list(range(SLOTS))
    first_idle = next(e for e in events if e.get("idle"))
    assert first_idle["idle"] == ["ev-1"] and all(e["idle"] == ["ev-1"] for e in events[events.index(first_idle):-1])
    assert first_idle["at"] - cut_at < deadline_s + 5, first_idle["at"] - cut_at  # one deadline, then no waiting
    assert noticed["error"] == "GridUnavailableError" and "grid service unavailable" in noticed["message"], noticed
    assert noticed["at"] - cut_at < keepalive_s + 10, noticed["at"] - cut_at
    assert closed_after < grid_keepalive_s + 10, closed_after
    print(f"ev-1 idle from {first_idle['at'] - cut_at:.1f} s after the cut; ev-1 noticed it after "
          f"{noticed['at'] - cut_at:.1f} s ({noticed['message']}); the grid closed its stream after "
          f"{closed_after:.1f} s")


def health(target: str):
    from common.proto import grid_pb2 as pb
    from common.proto import grid_pb2_grpc as pb_grpc

    with grpc.insecure_channel(target) as channel:
        return pb_grpc.GridStub(channel).Health(pb.HealthRequest(), timeout=5)


FIRST_DEADLINE_S = 90.0  # gRPC's default policy cut such an EV off after 60 to 80 s (4 to 5 pings)


@pytest.fixture(scope="module", autouse=True)
def lone_ev(tmp_path_factory) -> Iterator[Path]:
    """A grid of 2 EVs and the one EV that comes, started with the module: it waits FIRST_DEADLINE_S
    at the first slot, mostly asleep, so the module's other tests run meanwhile (its own grid and EV
    processes: nothing they freeze or cut is its)."""
    tmp_path = tmp_path_factory.mktemp("lone-ev")
    with grid_service(tmp_path, "--num-evs", "2", "--first-slot-deadline-s", str(FIRST_DEADLINE_S),
                      "--price-source", "synthetic", secret=SECRET) as (target, _):
        group = ProcessGroup(tmp_path / "evs")
        try:
            yield start_ev(group, target, "ev-0")
        finally:
            group.stop()


def test_an_ev_that_waits_a_minute_for_the_first_slot_keeps_its_connection(lone_ev):
    """One EV of two waits 90 s alone at the first slot (the other never comes: a fleet still
    starting). Its keepalive pings (every 15 s, no data in between) must not count as abuse: the grid
    permits one every 10 s, so the EV gets its slot at the deadline (an episode of the EVs that came),
    not a GOAWAY "too_many_pings" after the third ping."""
    from client.envs.remote_grid import KEEPALIVE_TIME_MS

    assert FIRST_DEADLINE_S > 5 * KEEPALIVE_TIME_MS / 1000
    wait_until(lambda: ev_finished(lone_ev), "the lone EV's first slot closes", timeout_s=FIRST_DEADLINE_S + 60)
    events = ev_events(lone_ev)
    assert [e.get("slot") for e in events[:-1]] == list(range(SLOTS)) and events[-1].get("done") == SLOTS, events
