"""Resume through the distributed path: a run stopped after round 0 and resumed ends where the local engine does.

Real processes (grid service, SuperLink, 3 SuperNodes, the ServerApp): `launch_local` with one round,
then again on the same folder with `resume` and two rounds. The second launch starts a fresh grid
service, which must open at round 1's first episode; each EV continues from its own state of round 0.
The per-episode rewards of both rounds equal the local engine's uninterrupted two-round run (the
distributed path equals the local engine: tests/test_distributed_equivalence.py).
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from distributed_helpers import BATCH, EPISODES, EVS, LOOP, ROUNDS

from common.run_spec import RunSpec
from fedv2g.launch import launch_local

pytestmark = pytest.mark.slow  # real processes or whole runs: outside the fast lane

def launch(out, rounds: int, resume: bool, seed: int = 0) -> int:
    run = RunSpec(num_evs=EVS, num_server_rounds=rounds, episodes_per_round=EPISODES, seed=seed,
                  gradient_steps=LOOP["gradient_steps_per_episode"], learning_starts=LOOP["learning_starts"],
                  batch_size=BATCH, first_slot_deadline_s=150, resume=resume)
    return launch_local(run, out, timeout_s=600)


def round_rewards(out, rnd: int) -> np.ndarray:
    replies = json.loads((out / "server" / f"round-{rnd:03d}.json").read_text())["replies"]
    assert sorted(r["ev"] for r in replies) == list(range(EVS))
    return np.mean([r["sum"] for r in replies], axis=0)  # mean over EVs, per episode


def test_resumed_distributed_run_ends_where_an_uninterrupted_one_does(tmp_path, local_engine_rewards):
    out = tmp_path / "dist"
    assert launch(out, 1, resume=False) == 0, (out / "logs" / "flwr-run.log").read_text()[-3000:]
    first = round_rewards(out, 0)
    assert not (out / "server" / "round-001.json").exists()
    # without resume, the folder's run is not taken for a new one
    with pytest.raises(ValueError, match="already holds a run; pass resume"):
        launch(out, ROUNDS, resume=False)
    # nor continued with settings that change what its rounds compute
    with pytest.raises(ValueError, match="with other settings: seed = 0 in the run, 1 now"):
        launch(out, ROUNDS, resume=True, seed=1)
    assert launch(out, ROUNDS, resume=True) == 0, (out / "logs" / "flwr-run.log").read_text()[-3000:]
    with (out / "server" / "metrics.csv").open() as f:
        rounds = [int(r["round"]) for r in csv.DictReader(f)]
    assert rounds == [0] * (EVS * EPISODES) + [1] * (EVS * EPISODES)  # round 0 was not run again
    dist = np.concatenate([first, round_rewards(out, 1)])
    local = local_engine_rewards
    assert local.shape == dist.shape == (ROUNDS * EPISODES,)
    np.testing.assert_allclose(dist, local, rtol=1e-5, atol=1e-5)
    for k in range(EVS):  # each EV keeps its last two rounds' states
        assert sorted(p.name for p in (out / "ev-state" / f"ev-{k}").iterdir()) == ["round-000.pt", "round-001.pt"]


def test_ev_state_of_the_round_before_is_what_a_round_loads(tmp_path):
    """A round run again (the server stopped after this EV had finished it) starts from the round
    before, not from this EV's own end of the interrupted round."""
    from client.client_app import save_state, state_before

    d = tmp_path / "ev-0"
    assert state_before(d, 0) is None  # never trained: the global model's first round
    for rnd in range(3):
        save_state(d, rnd, {"round": rnd}, state_before(d, rnd))
    assert sorted(p.name for p in d.iterdir()) == ["round-001.pt", "round-002.pt"]  # the last two
    assert state_before(d, 2) == d / "round-001.pt"  # round 2 run again
    assert state_before(d, 3) == d / "round-002.pt"  # the next round
    # this EV misses round 3; round 4 starts from round 2, which a re-run of round 4 needs again
    save_state(d, 4, {"round": 4}, state_before(d, 4))
    assert sorted(p.name for p in d.iterdir()) == ["round-002.pt", "round-004.pt"]
    assert state_before(d, 4) == d / "round-002.pt"
    (d / "round-x.pt").write_bytes(b"")  # a stray file is not a round
    assert state_before(d, 5) == d / "round-004.pt"


def test_server_records_the_run_config_and_refuses_a_resume_that_changes_it(tmp_path):
    from common.run_spec import RunSpec
    from server.checkpoints import check_or_save_run_config

    first = RunSpec(num_server_rounds=2, seed=3, episodes_per_round=2)
    check_or_save_run_config(tmp_path, first)
    more_rounds = RunSpec(num_server_rounds=6, seed=3, episodes_per_round=2, resume=True, slot_deadline_s=9.0)
    check_or_save_run_config(tmp_path, more_rounds)  # more rounds, another deadline: the same run
    other = RunSpec(num_server_rounds=6, seed=3, resume=True, episodes_per_round=5, algo="sac")
    with pytest.raises(ValueError) as err:
        check_or_save_run_config(tmp_path, other)
    message = str(err.value)
    assert "episodes-per-round = 2 in the run, 5 now" in message and "algo = 'fedsac' in the run" in message
