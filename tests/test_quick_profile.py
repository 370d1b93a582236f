"""The README's main job: FedSAC on the quick profile beats both reference policies on held-out days.

This runs the README's command itself (`fedv2g train --algo fedsac --profile quick`) on seeds 0, 1
and 2, all three at once (one run keeps about 1.2 of 2 cores busy; three keep both), on the prices
shipped with the project (no price folder is named, as on a fresh clone), and reads each run's
eval.json and metrics.csv: the 100 held-out weekdays, the trained policy's deterministic action
beside a uniform random policy and an always-charge-at-maximum policy on the same days, and the
stochastic training curve. It fails when a change to the world, the agent or the quick profile
leaves the trained fleet no better than either reference on any seed, or leaves its training curve
lower at the end than after the warm-up.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from fedv2g.engine import build_config

SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def main_jobs(tmp_path_factory) -> Iterator[dict[int, tuple[Path, subprocess.Popen]]]:
    """The README's main job on each seed, all started at once, each with its output folder. A run's
    numbers do not depend on what runs beside it (the same seed and the same torch threads)."""
    env = {k: v for k, v in os.environ.items() if k != "FEDV2G_PRICE_DIR"}
    jobs = {}
    for seed in SEEDS:
        out = tmp_path_factory.mktemp(f"seed-{seed}") / "fedsac-quick"
        cmd = [sys.executable, "-m", "fedv2g.cli", "train", "--algo", "fedsac", "--profile", "quick", "--seed",
               str(seed), "--out", str(out), "--no-progress"]
        with (out.parent / "train.log").open("w") as log:
            jobs[seed] = out, subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    yield jobs
    for _, job in jobs.values():
        job.kill()
        job.wait()


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_quick_fedsac_beats_random_and_always_max(main_jobs, seed: int) -> None:
    out, job = main_jobs[seed]
    assert job.wait(timeout=2400) == 0, (out.parent / "train.log").read_text()[-3000:]
    report = json.loads((out / "eval.json").read_text())
    fed, rnd, top = (report[k]["sum"] for k in ("fedsac", "random", "always-max"))
    assert report["fedsac"]["price_source"] == "isone" and report["fedsac"]["days"] == 100
    assert fed > rnd, f"seed {seed}: quick fedsac {fed:.1f} does not beat the random policy {rnd:.1f}"
    assert fed > top, f"seed {seed}: quick fedsac {fed:.1f} does not beat always-charge-at-maximum {top:.1f}"
    # The stochastic training curve: the last 10 episodes above the first 10 the learned policy played.
    loop = build_config("quick").loop
    first_learned = -(-loop.learning_starts // 24)
    with (out / "metrics.csv").open() as f:
        sums = np.array([float(r["sum"]) for r in csv.DictReader(f)])
    start, end = sums[first_learned:first_learned + 10].mean(), sums[-10:].mean()
    assert end > start, f"seed {seed}: training curve ends at {end:.1f} per episode, below its start {start:.1f}"
