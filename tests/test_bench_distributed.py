"""bench.distributed runs: the grid service and its EV processes on loopback, then the local engine beside them
(its numbers are the bench's, reported in docs/benchmarks.md)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from repo_paths import REPO


@pytest.mark.slow
def test_the_bench_runs_a_small_fleet_and_reports_every_slot() -> None:
    done = subprocess.run([sys.executable, "-m", "bench.distributed", "--num-evs", "2", "--episodes", "1",
                           "--warmup", "1"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert (report["evs"], report["slots_measured"], report["idle_ev_slots"]) == (2, 24, 0)
    assert report["episode_ms_local"] > 0 and report["overhead_vs_local"] > 0
