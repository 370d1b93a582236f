"""The README's main job: FedSAC on the quick profile beats both reference policies on held-out days.

This runs the README's command itself (`fedv2g train --algo fedsac --profile quick`) on seeds 0, 1
and 2, 3 to 6 minutes each on 2 cores, on the prices shipped with the project (no price folder is
named, as on a fresh clone), and reads each run's eval.json and metrics.csv: the 100 held-out
weekdays, the trained policy's deterministic action beside a uniform random policy and an
always-charge-at-maximum policy on the same days, and the stochastic training curve. It fails when
a change to the world, the agent or the quick profile leaves the trained fleet no better than either
reference on any seed, or leaves its training curve lower at the end than after the warm-up.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

from fedv2g.engine import build_config


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_quick_fedsac_beats_random_and_always_max(tmp_path: Path, seed: int) -> None:
    out = tmp_path / "fedsac-quick"
    env = {k: v for k, v in os.environ.items() if k != "FEDV2G_PRICE_DIR"}
    cmd = [sys.executable, "-m", "fedv2g.cli", "train", "--algo", "fedsac", "--profile", "quick", "--seed", str(seed),
           "--out", str(out), "--no-progress"]
    done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=1500)
    assert done.returncode == 0, done.stderr[-3000:]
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
