"""An EV's link when the grid service dies or freezes mid-episode (real processes, real signals),
and the grid's slot deadlines when the grid itself did not run for a while.

The EV must notice within a bounded time and say the grid is unavailable (GridUnavailableError),
not wait forever and not word it as a refusal of its request.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import time
from collections.abc import Iterator

import numpy as np
import pytest
from service_helpers import SECRET, grid_service

from client.envs.remote_grid import GridServiceError, GridUnavailableError, RemoteGridLink
from grid.clock import GridClock
from grid.errors import ClockError
from grid.membership import ev_token
from grid.service_config import GridServiceConfig

DEADLINE_S, MARGIN_S = 1.0, 2.0


@pytest.fixture
def grid(tmp_path):
    with grid_service(tmp_path, "--num-evs", "1", "--slots", "24", "--slot-deadline-s", str(DEADLINE_S),
                      "--first-slot-deadline-s", "3", "--price-source", "synthetic", secret=SECRET) as (target, proc):
        yield target, proc


@contextlib.contextmanager
def in_episode_zero(target: str) -> Iterator[RemoteGridLink]:
    """EV 0's link, its slot 0 of episode 0 done (the lone EV closes each slot), closed afterwards."""
    link = RemoteGridLink(target, "ev-0", None, ev_token(SECRET, "ev-0"), timeout_s=30, read_margin_s=MARGIN_S)
    try:
        link.begin_episode(0, 24)
        slot(link, 0)
        yield link
    finally:
        link.close()


def slot(link: RemoteGridLink, t: int):
    return link.exchange(0, t, np.array([link.bus_ids[0]]), np.array([0.01]))


def test_a_frozen_grid_is_noticed_within_the_slot_deadline_and_the_margin(grid):
    target, proc = grid
    with in_episode_zero(target) as link:
        os.kill(proc.pid, signal.SIGSTOP)  # the process stops answering; its connections stay open
        try:
            t0 = time.monotonic()
            with pytest.raises(GridUnavailableError, match="no broadcast of slot 1 of episode 0 within 3 s"):
                slot(link, 1)
            waited = time.monotonic() - t0
        finally:
            os.kill(proc.pid, signal.SIGCONT)
    assert DEADLINE_S + MARGIN_S - 0.1 <= waited < DEADLINE_S + MARGIN_S + 2.0, waited


def test_a_killed_grid_is_unavailable_not_a_refusal(grid):
    target, proc = grid
    with in_episode_zero(target) as link:
        proc.kill()
        proc.wait(10)
        t0 = time.monotonic()
        with pytest.raises(GridUnavailableError, match="unavailable") as err:
            slot(link, 1)
    assert "refused" not in str(err.value)
    assert time.monotonic() - t0 < DEADLINE_S + MARGIN_S + 2.0


def test_a_refusal_is_still_a_refusal(grid):
    target, _ = grid
    with in_episode_zero(target) as link, pytest.raises(
            GridServiceError, match="refused slot 5 of episode 0: FAILED_PRECONDITION") as err:
        slot(link, 5)  # a slot in the future
    assert not isinstance(err.value, GridUnavailableError)


def test_a_repeat_of_a_closed_slot_is_a_refusal_not_the_grid_gone(grid):
    """An EV that took the live grid for gone and replays its round meets its own counted slots again: the
    grid refuses them (ALREADY_EXISTS), and the EV ends its round instead of waiting for a grid that is there."""
    target, _ = grid
    with in_episode_zero(target) as link, pytest.raises(
            GridServiceError, match="refused slot 0 of episode 0: ALREADY_EXISTS") as err:
        slot(link, 0)  # slot 0 closed with this EV's power counted
    assert not isinstance(err.value, GridUnavailableError)


def test_a_stalled_grid_does_not_count_the_stall_against_an_open_slot(net74):
    """The grid's event loop held for 1.5 s (a stall, as a SIGSTOP or a long solve is) while slot 1, of a
    0.2 s deadline, waits for ev-1, whose submission is read 0.05 s after the loop runs again: it is
    counted, not refused as stale (the deadline's timer, due during the stall, would otherwise fire first)."""
    async def scenario() -> tuple[list[str], list[ClockError]]:
        cfg = GridServiceConfig(num_evs=2, slots_per_episode=4, slot_deadline_s=0.2, first_slot_deadline_s=0.5)
        world = GridClock(net74, cfg, SECRET)
        for i, ev in enumerate(("ev-0", "ev-1")):
            world.join(ev, [2 + 2 * i, 40], ev_token(SECRET, ev))
        results: list = []
        world.listen("ev-0", results.extend)
        refused: list[ClockError] = []

        def submit(ev: str, t: int) -> None:
            try:
                world.submit(ev, ev_token(SECRET, ev), 0, [(t, world.evs[ev].bus_ids[0], 0.01)])
            except ClockError as exc:
                refused.append(exc)

        submit("ev-0", 0)
        submit("ev-1", 0)  # slot 0 closes
        submit("ev-0", 1)  # slot 1 opens: its deadline starts
        await asyncio.sleep(0.05)
        time.sleep(1.5)  # the stall itself: nothing else on the loop runs
        asyncio.get_running_loop().call_later(0.05, submit, "ev-1", 1)
        for _ in range(200):  # up to 10 s
            if world.slot == 2:
                break
            await asyncio.sleep(0.05)
        return results[-1].idle, refused

    idle, refused = asyncio.run(scenario())
    assert refused == [] and idle == [], (idle, refused)
