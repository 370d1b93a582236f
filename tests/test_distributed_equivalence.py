"""Same config and seeds through the distributed path and the local engine: the same per-episode rewards.

3 EVs, 2 rounds of 2 episodes, learning from the second episode on (so weights change in between), in
the default world, whose training is one simulation carried from episode to episode: the EVs' state
crosses the round's end through each EV's round state file as it does through the local engine's fleet.
"""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from distributed_helpers import BATCH, EPISODES, EVS, LOOP, ROUNDS

from fedv2g.launch import REPO

pytestmark = pytest.mark.slow  # real processes or whole runs: outside the fast lane


def distributed_rewards(tmp_path, episode_batching: bool = False, episode_wire: str = "batch") -> np.ndarray:
    """The run through `fedv2g launch --local`, a process of its own (as a user starts it, and so that
    several can run at once: a launch owns its process's signal handlers)."""
    out = tmp_path / f"dist-{episode_batching}-{episode_wire}"
    settings = (f"gradient-steps={LOOP['gradient_steps_per_episode']} learning-starts={LOOP['learning_starts']} "
                f"batch-size={BATCH} first-slot-deadline-s=150")
    cmd = [sys.executable, "-m", "fedv2g", "launch", "--local", "--evs", str(EVS), "--rounds", str(ROUNDS),
           "--episodes", str(EPISODES), "--run-config", settings, "--out", str(out)]
    if episode_batching:
        cmd += ["--episode-batching", "--episode-wire", episode_wire]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    per_round = []
    for rnd in range(ROUNDS):
        replies = json.loads((out / "server" / f"round-{rnd:03d}.json").read_text())["replies"]
        assert sorted(r["ev"] for r in replies) == list(range(EVS))
        per_round.append(np.mean([r["sum"] for r in replies], axis=0))  # mean over EVs, per episode
    return np.concatenate(per_round)


SCHEDULES = {"per-slot": (False, "batch"), "episode-batching": (True, "batch"), "planned-slot-by-slot": (True, "slots")}


@pytest.fixture(scope="module")
def distributed(tmp_path_factory) -> dict[str, np.ndarray]:
    """Each schedule's distributed run, the three side by side: their numbers do not depend on timing
    (the first slot waits 150 s for the fleet, no EV is late), so they need not wait for each other."""
    base = tmp_path_factory.mktemp("distributed")
    with ThreadPoolExecutor(len(SCHEDULES)) as pool:
        runs = {name: pool.submit(distributed_rewards, base, *schedule) for name, schedule in SCHEDULES.items()}
        return {name: run.result() for name, run in runs.items()}


@pytest.mark.parametrize("schedule", list(SCHEDULES))
def test_distributed_equals_local(local_engine_rewards, distributed, schedule):
    local = local_engine_rewards
    dist = distributed[schedule]
    assert local.shape == dist.shape == (ROUNDS * EPISODES,)
    np.testing.assert_allclose(dist, local, rtol=1e-5, atol=1e-5)
    # and the episodes differ from one another (the check is not between constants)
    assert len(set(np.round(local, 6))) == ROUNDS * EPISODES
