"""What a distributed run's resume reads: each EV's state of the round before the one it runs, and the run's
recorded settings, which a resume must keep. A resumed launch itself, its ServerApp and
then its SuperLink killed mid-round and ending where the uninterrupted run ends, is tests/test_distributed_chaos.py."""

from __future__ import annotations

import pytest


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
