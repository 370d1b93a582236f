"""Same config and seeds through the distributed path and the local engine: the same per-episode rewards.

3 EVs, 2 rounds of 2 episodes, learning from the second episode on (so weights change in between), in
the default world, whose training is one simulation carried from episode to episode: the EVs' state
crosses the round's end through each EV's round state file as it does through the local engine's fleet.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from common.ev_config import EVWorldConfig
from common.run_config import FlowerRunConfig
from fedv2g.engine import LocalEngine, TrainConfig
from fedv2g.launch import launch_local

pytestmark = pytest.mark.slow  # real processes or whole runs: outside the fast lane

EVS, ROUNDS, EPISODES = 3, 2, 2
LOOP = {"learning_starts": 24, "gradient_steps_per_episode": 2}
BATCH = 16
# The distributed run's agent settings (its run config's defaults), given to the local engine too
DEFAULTS = FlowerRunConfig()
AGENT = {"batch_size": BATCH, "gamma": DEFAULTS.gamma, "idle_band": DEFAULTS.idle_band,
         "init_alpha": DEFAULTS.init_alpha}


@pytest.fixture(scope="module")
def local(tmp_path_factory) -> np.ndarray:
    """The local engine's per-episode rewards, run once for every distributed schedule."""
    return local_rewards(tmp_path_factory.mktemp("local-engine"))


def local_rewards(tmp_path) -> np.ndarray:
    base = EVWorldConfig()
    world = base.model_copy(update={"fleet": base.fleet.model_copy(update={"n_evs": EVS})})
    cfg = TrainConfig(algo="fedsac", seed=0, rounds=ROUNDS, episodes_per_round=EPISODES, loop=LOOP,
                      agent=AGENT, world=world)
    LocalEngine(cfg, tmp_path / "local", progress=False).train()
    with (tmp_path / "local" / "metrics.csv").open() as f:
        return np.array([float(r["sum"]) for r in csv.DictReader(f)])


def distributed_rewards(tmp_path, episode_batching: bool = False, episode_wire: str = "batch") -> np.ndarray:
    out = tmp_path / f"dist-{episode_batching}-{episode_wire}"
    run = FlowerRunConfig(num_evs=EVS, num_server_rounds=ROUNDS, episodes_per_round=EPISODES,
                          gradient_steps=LOOP["gradient_steps_per_episode"], learning_starts=LOOP["learning_starts"],
                          batch_size=BATCH, first_slot_deadline_s=150, episode_batching=episode_batching,
                          episode_wire=episode_wire)
    rc = launch_local(run, out, timeout_s=600)
    assert rc == 0, (out / "logs" / "flwr-run.log").read_text()[-3000:]
    per_round = []
    for rnd in range(ROUNDS):
        replies = json.loads((out / "server" / f"round-{rnd:03d}.json").read_text())["replies"]
        assert sorted(r["ev"] for r in replies) == list(range(EVS))
        per_round.append(np.mean([r["sum"] for r in replies], axis=0))  # mean over EVs, per episode
    return np.concatenate(per_round)


@pytest.mark.parametrize(("episode_batching", "episode_wire"), [(False, "batch"), (True, "batch"), (True, "slots")],
                         ids=["per-slot", "episode-batching", "planned-slot-by-slot"])
def test_distributed_equals_local(tmp_path, local, episode_batching, episode_wire):
    dist = distributed_rewards(tmp_path, episode_batching, episode_wire)
    assert local.shape == dist.shape == (ROUNDS * EPISODES,)
    np.testing.assert_allclose(dist, local, rtol=1e-5, atol=1e-5)
    # and the episodes differ from one another (the check is not between constants)
    assert len(set(np.round(local, 6))) == ROUNDS * EPISODES
