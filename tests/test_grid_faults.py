"""An EV's link when the grid service dies or freezes mid-episode (real processes, real signals).

The EV must notice within a bounded time and say the grid is unavailable (GridUnavailableError),
not wait forever and not word it as a refusal of its request.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Iterator

import numpy as np
import pytest
from service_helpers import SECRET, grid_service

from client.envs.remote_grid import GridServiceError, GridUnavailableError, RemoteGridLink
from grid.world import ev_token

DEADLINE_S, MARGIN_S = 1.0, 2.0


@pytest.fixture
def grid(tmp_path):
    with grid_service(tmp_path, "--evs", "1", "--slots", "24", "--deadline", str(DEADLINE_S), "--first-deadline",
                      "3", "--price-source", "synthetic", secret=SECRET) as (target, proc):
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
