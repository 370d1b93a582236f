"""An EV's link when the grid service dies or freezes mid-episode (real processes, real signals).

The EV must notice within a bounded time and say the grid is unavailable (GridUnavailableError),
not wait forever and not word it as a refusal of its request.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from service_helpers import grid_service

from client.envs.remote_grid import GridServiceError, GridUnavailableError, RemoteGridLink
from grid.world import ev_token

SECRET = b"a-test-secret-of-enough-bytes"
DEADLINE_S, MARGIN_S = 1.0, 2.0


@pytest.fixture
def grid(tmp_path):
    with grid_service(tmp_path, "--evs", "1", "--slots", "24", "--deadline", str(DEADLINE_S), "--first-deadline",
                      "3", "--price-source", "synthetic", secret=SECRET) as (target, proc):
        yield target, proc


def one_ev(target: str) -> RemoteGridLink:
    return RemoteGridLink(target, "ev-0", None, ev_token(SECRET, "ev-0"), timeout_s=30, read_margin_s=MARGIN_S)


def slot(link: RemoteGridLink, t: int):
    return link.exchange(0, t, np.array([link.bus_ids[0]]), np.array([0.01]))


def test_a_frozen_grid_is_noticed_within_the_slot_deadline_and_the_margin(grid):
    target, proc = grid
    link = one_ev(target)
    try:
        link.begin_episode(0, 24)
        slot(link, 0)
        os.kill(proc.pid, signal.SIGSTOP)  # the process stops answering; its connections stay open
        t0 = time.monotonic()
        with pytest.raises(GridUnavailableError, match="no broadcast of slot 1 of episode 0 within 3 s"):
            slot(link, 1)
        waited = time.monotonic() - t0
        assert DEADLINE_S + MARGIN_S - 0.1 <= waited < DEADLINE_S + MARGIN_S + 2.0, waited
    finally:
        os.kill(proc.pid, signal.SIGCONT)
        link.close()


def test_a_killed_grid_is_unavailable_not_a_refusal(grid):
    target, proc = grid
    link = one_ev(target)
    try:
        link.begin_episode(0, 24)
        slot(link, 0)
        proc.kill()
        proc.wait(10)
        t0 = time.monotonic()
        with pytest.raises(GridUnavailableError, match="unavailable") as err:
            slot(link, 1)
        assert "refused" not in str(err.value)
        assert time.monotonic() - t0 < DEADLINE_S + MARGIN_S + 2.0
    finally:
        link.close()


def test_a_refusal_is_still_a_refusal(grid):
    target, _ = grid
    link = one_ev(target)
    try:
        link.begin_episode(0, 24)
        with pytest.raises(GridServiceError, match="refused slot 5 of episode 0: FAILED_PRECONDITION") as err:
            slot(link, 5)  # a slot in the future
        assert not isinstance(err.value, GridUnavailableError)
    finally:
        link.close()
