"""bench.chaos's fault schedule: what each seed places where (the supervised runs themselves are the bench's,
reported in docs/reliability.md)."""

from __future__ import annotations

from dataclasses import asdict

import pytest

from bench.chaos import SLOTS, growth, replayed, schedule


@pytest.mark.parametrize("seed", range(12))
def test_a_seed_places_every_fault_in_its_phase(seed: int) -> None:
    plan = schedule(seed, evs=6, rounds=10, episodes=2)
    kinds = [f.kind for f in plan.faults]
    assert sorted(kinds) == sorted(["ev-kill"] * 4 + ["grid-kill-mid", "grid-kill-between", "grid-kill-late",
                                                      "grid-freeze", "superlink-kill", "serverapp-kill",
                                                      "link-freeze-short", "link-freeze-long"])
    by = {f.kind: f for f in plan.faults}
    kills = [f for f in plan.faults if f.kind == "ev-kill"]
    assert len({f.round for f in kills}) == 4 and all(0 <= f.ev < 6 and 1 <= f.slot < SLOTS - 1 for f in kills)
    # an EV killed in a round replies in the next: no kill of the same EV in the round before or after
    assert all(a.ev != b.ev for a in kills for b in kills if b.round == a.round + 1)
    grid = [f for f in plan.faults if f.kind.startswith("grid-")]
    # the SuperLink dies before every grid fault (they fall in the launch its resume began), the ServerApp
    # in the round of the last grid kill, after it, and no round holds two faults otherwise
    assert all(by["superlink-kill"].round < f.round for f in grid)
    assert by["serverapp-kill"].round == max(f.round for f in grid if f.kind != "grid-freeze")
    assert plan.faults.index(by["serverapp-kill"]) > max(plan.faults.index(f) for f in grid if "kill" in f.kind)
    # each link freeze in an EV kill's round, of another EV, the two of two EVs
    links = [f for f in plan.faults if f.kind.startswith("link-freeze")]
    killed = {f.round: f.ev for f in kills}
    assert all(killed.get(f.round, f.ev) != f.ev for f in links) and len({f.ev for f in links}) == 2
    assert all(1 <= f.slot <= SLOTS - 2 for f in links)
    rounds = [f.round for f in plan.faults if f.kind not in ("serverapp-kill", "link-freeze-short", "link-freeze-long")]
    assert len(set(rounds)) == len(rounds) and 0 not in rounds
    assert by["grid-kill-between"].slot == SLOTS and by["grid-kill-between"].episode == 0
    assert [f.position(2) for f in plan.faults] == sorted(f.position(2) for f in plan.faults)
    assert schedule(seed, 6, 10, 2).faults == plan.faults  # the seed gives the schedule


def test_transparent_schedules_and_replays() -> None:
    plan = schedule(3, evs=6, rounds=10, episodes=2, transparent=True)
    assert sorted(f.kind for f in plan.faults) == sorted(["grid-kill-mid", "grid-kill-between", "grid-freeze",
                                                          "superlink-kill", "serverapp-kill"])
    report = {"seed": 3, "evs": 6, "rounds": 10, "episodes": 2, "transparent": True,
              "faults": [{**asdict(f), "landed": {"in_phase": True}} for f in plan.faults]}
    assert replayed(report).faults == plan.faults  # a report's positions, injected again
    with pytest.raises(ValueError, match="too few faults"):
        schedule(0, evs=6, rounds=6, episodes=2)


def test_growth_fits_rss_over_the_last_half_and_bounds_fds_and_threads_by_rounds_10_to_15() -> None:
    def sample(rnd: int, rss: float, fds: int) -> dict:
        return {"round": rnd, "processes": {"grid": {"rss_mb": rss, "fds": fds, "threads": 8}}, "disk_mb": 1.0}

    flat = [sample(r, 200.0 + (r % 2), 30) for r in range(40)]
    g = growth(flat)["grid"]
    assert g["rss_within_bound"] and abs(g["rss_rise_mb"]) < 1 and g["fds_growth"] == 0 and g["threads_growth"] == 0
    leaking = [sample(r, 200.0 + 2.0 * r, 30 + (r > 20)) for r in range(40)]
    g = growth(leaking)["grid"]
    assert not g["rss_within_bound"] and g["rss_rise_mb"] == pytest.approx(38.0) and g["fds_growth"] > 0


def test_a_faults_phase_is_read_from_where_the_grid_stood_when_it_was_injected() -> None:
    from bench.chaos import Fault, Plan, in_phase_at

    plan = Plan(0, 6, 10, 2, False)
    kill = Fault("ev-kill", 3, 1, 5, ev=2)  # round 3: episodes 6 and 7
    assert in_phase_at(kill, 6, 1, plan) and in_phase_at(kill, 7, SLOTS - 1, plan)
    assert not in_phase_at(kill, 6, 0, plan) and not in_phase_at(kill, 7, SLOTS, plan)
    mid = Fault("grid-kill-mid", 3, 0, 10)
    assert in_phase_at(mid, 6, 1, plan) and not in_phase_at(mid, 6, SLOTS - 1, plan)
