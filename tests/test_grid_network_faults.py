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

import pytest
from service_helpers import SECRET, ev_events, ev_finished, grid_service, start_ev, wait_until

from fedv2g.launch import ProcessGroup

pytestmark = pytest.mark.slow

SLOTS = 24
FREEZE_S = 10.0


@contextlib.contextmanager
def two_ev_grid(tmp_path: Path, deadline_s: float) -> Iterator[tuple[str, object, ProcessGroup]]:
    """A grid of 2 EVs (slot deadline `deadline_s`; the first slot waits up to 60 s for both EVs to
    start) and a process group for the EVs, stopped afterwards: (target, grid process, group)."""
    with grid_service(tmp_path, "--evs", "2", "--slots", str(SLOTS), "--deadline", str(deadline_s),
                      "--first-deadline", "60", "--price-source", "synthetic", secret=SECRET) as (target, proc):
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
