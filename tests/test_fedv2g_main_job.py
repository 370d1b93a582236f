"""The README's main job: FedSAC with the discrete head, placed between the random fleet and the clairvoyant.

This runs the README's command itself (`fedv2g train --algo fedsac-discrete --profile quick-discrete`) on seed
0 (FEDV2G_MAIN_JOB_SEEDS=0,1,2: on the three seeds of the README's table, all at once), started with the suite
at the lowest CPU priority (tests/background.py), on the prices shipped with the project (no price folder is
named, as on a fresh clone), in the default world, and reads each run's eval.json and metrics.csv: the 100
held-out weekdays, the trained policy's seeded draws beside the hand-written fleets on the same days (random,
always-charge, least laxity, the spread), and the stochastic training curve. The clairvoyant schedule of those
days is the committed study's (results/study/runs/clairvoyant.json; the test days and drivers do not depend on
the seed), not recomputed. It fails when the trained fleet's place, (sum - random) / (clairvoyant - random),
is below PLACE on any seed, when its sum is not above always-charge's, least laxity's and the spread's, or
when its training curve ends lower than after the warm-up.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest
from background import REPO, SEEDS

from common.run_profiles import build_spec
from fedv2g.results import read_eval

PLACE = 0.62  # the main job's least place between random (0) and the clairvoyant schedule (1)
ALGO = "fedsac-discrete"
BEATS = ("always-max", "least-laxity", "spread")  # the hand-written fleets it must stand above on every seed
CLAIRVOYANT = REPO / "results" / "study" / "runs" / "clairvoyant.json"


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_the_main_job_stands_above_every_hand_written_deadline_fleet(background_job, seed: int) -> None:
    out, job = background_job.procs[seed]
    assert job.wait(timeout=2400) == 0, (out.parent / "train.log").read_text()[-3000:]
    report = read_eval(out / "eval.json").policies
    fed, rnd = report[ALGO]["sum"], report["random"]["sum"]
    clairvoyant = read_eval(CLAIRVOYANT).policies["clairvoyant"]
    assert report[ALGO]["price_source"] == "isone" and report[ALGO]["days"] == 100
    assert report[ALGO]["test_action"] == "sample"
    assert (clairvoyant["first_day"], clairvoyant["last_day"]) == (report[ALGO]["first_day"], report[ALGO]["last_day"])
    place = (fed - rnd) / (clairvoyant["sum"] - rnd)
    assert place >= PLACE, (f"seed {seed}: the main job's {fed:.1f} stands at {place:.2f} between random {rnd:.1f} "
                            f"and the clairvoyant {clairvoyant['sum']:.1f}, below {PLACE}")
    for rule in BEATS:
        assert fed > report[rule]["sum"], f"seed {seed}: the main job's {fed:.1f}, {rule} {report[rule]['sum']:.1f}"
    # The stochastic training curve: the last 10 episodes above the first 10 the learned policy played.
    first_learned = -(-build_spec("quick-discrete").learning_starts // 24)
    with (out / "metrics.csv").open() as f:
        sums = np.array([float(r["sum"]) for r in csv.DictReader(f)])
    start, end = sums[first_learned:first_learned + 10].mean(), sums[-10:].mean()
    assert end > start, f"seed {seed}: training curve ends at {end:.1f} per episode, below its start {start:.1f}"
