"""The README's main job: FedSAC on the quick profile, placed between the random fleet and the clairvoyant.

This runs the README's command itself (`fedv2g train --algo fedsac --profile quick`) on seeds 0, 1
and 2, all three at once (one run keeps about 1.2 of 2 cores busy; three keep both), on the prices
shipped with the project (no price folder is named, as on a fresh clone), in the default world, and
reads each run's eval.json and metrics.csv: the 100 held-out weekdays, the trained policy's
deterministic action beside a uniform random policy on the same days, and the stochastic training
curve. The clairvoyant schedule of those days is the committed study's (results/study/runs/
clairvoyant.json; the test days and drivers do not depend on the seed), not recomputed. It fails
when the trained fleet's place, (sum - random) / (clairvoyant - random), is below 0.35 on any seed,
or when its training curve ends lower than after the warm-up.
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
PLACE = 0.35  # the main job's least place between random (0) and the clairvoyant schedule (1)
CLAIRVOYANT = REPO / "results" / "study" / "runs" / "clairvoyant.json"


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
def test_quick_fedsac_stands_past_a_third_of_the_way_to_the_clairvoyant(main_jobs, seed: int) -> None:
    out, job = main_jobs[seed]
    assert job.wait(timeout=2400) == 0, (out.parent / "train.log").read_text()[-3000:]
    report = json.loads((out / "eval.json").read_text())
    fed, rnd = report["fedsac"]["sum"], report["random"]["sum"]
    clairvoyant = json.loads(CLAIRVOYANT.read_text())
    assert report["fedsac"]["price_source"] == "isone" and report["fedsac"]["days"] == 100
    assert (clairvoyant["first_day"], clairvoyant["last_day"]) == (report["fedsac"]["first_day"],
                                                                   report["fedsac"]["last_day"])
    place = (fed - rnd) / (clairvoyant["sum"] - rnd)
    assert place >= PLACE, (f"seed {seed}: quick fedsac {fed:.1f} stands at {place:.2f} between random {rnd:.1f} "
                            f"and the clairvoyant {clairvoyant['sum']:.1f}, below {PLACE}")
    # The stochastic training curve: the last 10 episodes above the first 10 the learned policy played.
    loop = build_config("quick").loop
    first_learned = -(-loop.learning_starts // 24)
    with (out / "metrics.csv").open() as f:
        sums = np.array([float(r["sum"]) for r in csv.DictReader(f)])
    start, end = sums[first_learned:first_learned + 10].mean(), sums[-10:].mean()
    assert end > start, f"seed {seed}: training curve ends at {end:.1f} per episode, below its start {start:.1f}"
