"""bench.grid_load at a tiny size: real grid, worker and hostile processes, its JSON line, and a clean stop."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from repo_paths import REPO

from common.processes import process_tree, start_time

TINY = ["--clients", "20", "--workers", "2", "--episodes", "2", "--fleet", "10", "--fleet-workers", "1",
        "--hostile", "5", "--hostile-workers", "1", "--hostile-episodes", "1", "--hostile-rounds", "1"]


def bench(*args: str, **kwargs: object) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "bench.grid_load", *args], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kwargs)  # type: ignore[call-overload]


@pytest.mark.slow
def test_a_tiny_run_reports_every_figure_and_loses_nothing():
    proc = bench(*TINY)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err[-3000:]
    result = json.loads(out.strip().splitlines()[-1])
    for key in ("clients", "slot_p50_ms", "slot_p99_ms", "lost", "rss_growth_mb", "hostile_slowdown", "episodes",
                "grid_cpu_s", "client_p99_ms", "hostile_statuses", "others_cpu_s"):
        assert key in result, key
    assert (result["clients"], result["episodes"], result["slots"]) == (20, 2, 48)
    assert result["lost"] == 0 and result["fleet_lost"] == 0 and result["short_slots"] == 0
    assert 0 < result["slot_p50_ms"] <= result["slot_p99_ms"]
    assert isinstance(result["rss_growth_mb"], float) and result["grid_cpu_s"] > 0
    assert result["hostile_slowdown"] < 1
    # every kind was sent, and each got the status the grid must answer it with
    expected = result["hostile_expected"]
    assert len(expected) >= 10 and set(result["hostile_statuses"]) == set(expected)
    # each kind met its refusal (a join may meet the join rate limit instead, also a refusal of its kind)
    assert all(result["hostile_statuses"][kind].get(statuses[0], 0) > 0 for kind, statuses in expected.items())
    assert result["hostile_all_refused"] and result["hostile_unexpected"] == {}


def test_ctrl_c_stops_the_grid_and_every_worker():
    proc = bench("--clients", "10", "--workers", "2", "--episodes", "50", "--parts", "load",
                 start_new_session=True)
    assert proc.stderr is not None
    try:
        deadline = time.monotonic() + 60
        while "joined" not in (line := proc.stderr.readline()):
            assert line and time.monotonic() < deadline, "the bench's clients never joined"
        tree = process_tree([proc.pid])
        assert len(tree) >= 4  # the bench, its grid and two workers
        os.kill(proc.pid, signal.SIGINT)
        proc.wait(timeout=30)
        time.sleep(0.5)
        assert [pid for pid, started in tree.items() if start_time(pid) == started] == []
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
