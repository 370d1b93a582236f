"""A late EV catches up instead of losing its round (real grid process, real EV processes).

An EV stopped past its slot's deadline (SIGSTOP: a process that did not run, as on a loaded machine)
or started after its episode closed is not refused: it finishes its episodes, and for every slot the
grid counted it idle its own record says power 0 with an unchanged SoC, as many slots as the grid's
own count of idle EV-slots.
"""

from __future__ import annotations

import os
import re
import signal

import pytest
from service_helpers import SECRET, ev_events, ev_finished, grid_service, start_learning_ev, wait_until

from common.run_spec import RunSpec
from fedv2g.loopback_launcher import ProcessGroup

pytestmark = pytest.mark.slow


def run_config(**overrides) -> str:
    return RunSpec(num_evs=2, seed=3, num_server_rounds=1, episodes_per_round=2, price_source="synthetic",
                   slot_deadline_s=1.0, first_slot_deadline_s=4.0, learning_starts=24, batch_size=16,
                   gradient_steps=2, **overrides).to_text()


def episodes(log) -> dict[int, list[dict]]:
    return {e["episode"]: e["slots"] for e in ev_events(log) if "episode" in e}


def grid_idle(grid_log: str) -> dict[int, int]:
    """Idle EV-slots per episode, as the grid's own log line counts them."""
    line = r"episode (\d+): \d+ EVs, \d+ slots in [\d.]+ s, (\d+) idle"
    return {int(e): int(n) for e, n in re.findall(line, grid_log)}


def check_idle_on_both_sides(slots: list[dict]) -> int:
    """Where the grid did not count the EV, the EV's battery took power 0; returns how many such slots."""
    missed = [s for s in slots if not s["counted"]]
    for s in missed:
        assert s["power"] == 0.0 and s["rate"] == 0.0, s
        if s["plugged"]:
            assert s["soc"] == pytest.approx(s["soc_before"], abs=1e-12), s
    return len(missed)


def run_pair(tmp_path, text: str, late, pauses=(0.1, 0.1)) -> tuple[dict, dict, str]:
    """ev-0 and ev-1 against one grid of the run; `late(group, logs, go)` makes ev-1 late. Returns both
    EVs' episode records and the grid's log."""
    with grid_service(tmp_path, "--run-config", text, secret=SECRET) as (target, _):
        group = ProcessGroup(tmp_path / "evs")
        try:
            logs = [start_learning_ev(group, target, k, text, tmp_path / f"go-{k}", pause_s=pauses[k]) for k in (0, 1)]
            wait_until(lambda: all(any("joined" in e for e in ev_events(log)) for log in logs), "both EVs joined",
                       timeout_s=120)
            late(group, logs, lambda k: (tmp_path / f"go-{k}").touch())
            wait_until(lambda: all(ev_finished(log) for log in logs), "both EVs finished", timeout_s=180)
            for log in logs:
                assert any("done" in e for e in ev_events(log)), log.read_text()[-3000:]
            grid_log = next(tmp_path.glob("grid-*.log")).read_text()
            return episodes(logs[0]), episodes(logs[1]), grid_log
        finally:
            group.stop()


def test_an_ev_stopped_past_a_slots_deadline_catches_up_per_slot(tmp_path):
    def late(group, logs, go):
        go(0)
        go(1)
        wait_until(lambda: sum("slot" in e for e in ev_events(logs[1])) >= 5, "ev-1 at slot 5", timeout_s=60)
        os.kill(group.proc("learning-ev-1").pid, signal.SIGSTOP)
        try:  # past slot deadlines: ev-0 goes on alone
            stopped_at = sum("slot" in e for e in ev_events(logs[0]))
            wait_until(lambda: sum("slot" in e for e in ev_events(logs[0])) >= stopped_at + 4, "ev-0 four slots on",
                       timeout_s=60)
        finally:
            os.kill(group.proc("learning-ev-1").pid, signal.SIGCONT)

    ev0, ev1, grid_log = run_pair(tmp_path, run_config(), late)
    assert sorted(ev1) == [0, 1] and all(s["counted"] for e in ev0.values() for s in e)
    missed = {e: check_idle_on_both_sides(slots) for e, slots in ev1.items()}
    assert missed[0] >= 3, missed  # it missed the slots while stopped, then counted again
    assert ev1[0][-1]["counted"] and all(s["counted"] for s in ev1[1])
    assert grid_idle(grid_log) == missed, grid_log[-3000:]


def test_an_ev_whose_batched_episode_closed_without_it_catches_up_and_is_waited_for_again(tmp_path):
    def late(group, logs, go):
        go(0)  # ev-0 alone: episode 0 closes at its first deadline, ev-1 idle throughout
        wait_until(lambda: len(episodes(logs[0])) >= 1, "ev-0's episode 0", timeout_s=60)
        go(1)

    text = run_config(episode_batching=True, episode_wire="batch")
    # ev-0 takes 2.4 s an episode: ev-1, back from being late, is in time for episode 1, which waits for it.
    ev0, ev1, grid_log = run_pair(tmp_path, text, late, pauses=(0.1, 0.0))
    missed = {e: check_idle_on_both_sides(slots) for e, slots in ev1.items()}
    assert missed == {0: 24, 1: 0}, missed  # the whole of episode 0, stepped again at power 0; then counted
    assert all(s["counted"] for e in ev0.values() for s in e)
    assert grid_idle(grid_log) == missed, grid_log[-3000:]
