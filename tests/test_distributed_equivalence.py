"""Same config and seeds through the distributed path and the local engine: the same per-episode rewards.

3 EVs, 2 rounds of 2 episodes, learning from the second episode on (so weights change in between), in
the default world, whose training is one simulation carried from episode to episode: the EVs' state
crosses the round's end through each EV's round state file as it does through the local engine's fleet.
"""

from __future__ import annotations

import json
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from distributed_helpers import EPISODES, EVS, REPO, ROUNDS, launch_cmd, local_rewards

pytestmark = pytest.mark.slow  # real processes or whole runs: outside the fast lane


def distributed_rewards(out: Path) -> np.ndarray:
    """A finished launch's per-episode rewards (mean over EVs), both rounds."""
    per_round = []
    for rnd in range(ROUNDS):
        replies = json.loads((out / "server" / f"round-{rnd:03d}.json").read_text())["replies"]
        assert sorted(r["ev"] for r in replies) == list(range(EVS))
        per_round.append(np.mean([r["sum"] for r in replies], axis=0))  # mean over EVs, per episode
    return np.concatenate(per_round)


SCHEDULES = {"per-slot": (), "episode-batching": ("--episode-batching", "--episode-wire", "batch"),
             "planned-slot-by-slot": ("--episode-batching", "--episode-wire", "slots")}


@pytest.fixture(scope="module")
def distributed(tmp_path_factory, reference_launch) -> dict[str, np.ndarray]:
    """Each schedule's distributed run, the three side by side: their numbers do not depend on timing
    (the deadlines are far above any wait, no EV is late), so they need not wait for each other. The
    per-slot run is the session's reference launch (the fault schedule's short form's twin)."""
    base = tmp_path_factory.mktemp("distributed")

    def launched(name: str) -> Path:
        if not SCHEDULES[name]:
            return reference_launch.done()
        out = base / name
        done = subprocess.run(launch_cmd(out, *SCHEDULES[name]), cwd=REPO, capture_output=True, text=True,
                              timeout=900)
        assert done.returncode == 0, done.stderr[-3000:]
        return out

    with ThreadPoolExecutor(len(SCHEDULES)) as pool:
        runs = {name: pool.submit(launched, name) for name in SCHEDULES}
        return {name: distributed_rewards(run.result()) for name, run in runs.items()}


@pytest.mark.parametrize("schedule", list(SCHEDULES))
def test_distributed_equals_local(local_engine_rewards, distributed, schedule):
    local = local_engine_rewards
    dist = distributed[schedule]
    assert local.shape == dist.shape == (ROUNDS * EPISODES,)
    np.testing.assert_allclose(dist, local, rtol=1e-5, atol=1e-5)
    # and the episodes differ from one another (the check is not between constants)
    assert len(set(np.round(local, 6))) == ROUNDS * EPISODES


def test_the_discrete_head_distributed_equals_local(tmp_path):
    """fedsac-discrete (SAC-Discrete, FedAvg of its categorical actor and Q(s, .) critics) through
    `fedv2g launch --local --num-evs 3 --num-server-rounds 2` computes the local engine's rewards."""
    done = subprocess.run(launch_cmd(tmp_path / "launch", "--algo", "fedsac-discrete"), cwd=REPO,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    local = local_rewards(tmp_path, "fedsac-discrete")
    dist = distributed_rewards(tmp_path / "launch")
    assert local.shape == dist.shape == (ROUNDS * EPISODES,)
    np.testing.assert_allclose(dist, local, rtol=1e-5, atol=1e-5)
    assert len(set(np.round(local, 6))) == ROUNDS * EPISODES
