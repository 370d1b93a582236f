"""The README's main job: FedSAC on the quick profile, placed between the random fleet and the clairvoyant.

This runs the README's command itself (`fedv2g train --algo fedsac --profile quick`) on seeds 0, 1
and 2, all three at once, started with the suite at the lowest CPU priority (tests/background.py), on the prices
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

import numpy as np
import pytest
from background import REPO, SEEDS

from common.run_spec import build_spec
from fedv2g.results import read_eval

PLACE = 0.35  # the main job's least place between random (0) and the clairvoyant schedule (1)
CLAIRVOYANT = REPO / "results" / "study" / "runs" / "clairvoyant.json"


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_quick_fedsac_stands_past_a_third_of_the_way_to_the_clairvoyant(background_job, seed: int) -> None:
    out, job = background_job.procs[seed]
    assert job.wait(timeout=2400) == 0, (out.parent / "train.log").read_text()[-3000:]
    report = read_eval(out / "eval.json").policies
    fed, rnd = report["fedsac"]["sum"], report["random"]["sum"]
    clairvoyant = read_eval(CLAIRVOYANT).policies["clairvoyant"]
    assert report["fedsac"]["price_source"] == "isone" and report["fedsac"]["days"] == 100
    assert (clairvoyant["first_day"], clairvoyant["last_day"]) == (report["fedsac"]["first_day"],
                                                                   report["fedsac"]["last_day"])
    place = (fed - rnd) / (clairvoyant["sum"] - rnd)
    assert place >= PLACE, (f"seed {seed}: quick fedsac {fed:.1f} stands at {place:.2f} between random {rnd:.1f} "
                            f"and the clairvoyant {clairvoyant['sum']:.1f}, below {PLACE}")
    # The stochastic training curve: the last 10 episodes above the first 10 the learned policy played.
    first_learned = -(-build_spec("quick").learning_starts // 24)
    with (out / "metrics.csv").open() as f:
        sums = np.array([float(r["sum"]) for r in csv.DictReader(f)])
    start, end = sums[first_learned:first_learned + 10].mean(), sums[-10:].mean()
    assert end > start, f"seed {seed}: training curve ends at {end:.1f} per episode, below its start {start:.1f}"
