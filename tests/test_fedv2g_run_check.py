"""fedv2g.run_check on a real launch folder (the distributed tests' small run, uninterrupted): every
invariant holds there, and each doctored copy fails the invariant it breaks."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
from distributed_helpers import EPISODES, EVS, ROUNDS

from fedv2g.run_check import check_run, file_sha256, grid_episode_idle

pytestmark = pytest.mark.slow  # a real launch (the shared reference run): outside the fast lane


@pytest.fixture(scope="module")
def run(reference_launch) -> Path:
    return reference_launch.done()


def doctored(run: Path, tmp_path: Path, change: Callable[[Path], None]) -> Path:
    copy = tmp_path / "doctored"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns("flwr-home", "superlink.db*"))
    change(copy)
    return copy


def edit_round(copy: Path, rnd: int, change: Callable[[dict], None]) -> None:
    path = copy / "server" / f"round-{rnd:03d}.json"
    record = json.loads(path.read_text())
    change(record)
    path.write_text(json.dumps(record, indent=1))


def test_an_uninterrupted_run_holds_every_invariant(run: Path) -> None:
    found = check_run(run, twin=run)
    assert found.ok, found.problems
    assert (found.rounds_completed, found.lost_transitions, found.doubled_transitions) == (ROUNDS, 0, 0)
    # the replies say what the grid counted: every EV-slot of every episode, none idle
    assert grid_episode_idle(run / "logs" / "grid.log") == {e: (0, EVS * 24) for e in range(ROUNDS * EPISODES)}
    replies = json.loads((run / "server" / "round-001.json").read_text())["replies"]
    assert all(r["idle"] == [0] * EPISODES and r["replay"] == 24 * EPISODES * ROUNDS for r in replies)


def test_a_doubled_round_is_found(run: Path, tmp_path: Path) -> None:
    def double(copy: Path) -> None:
        metrics = copy / "server" / "metrics.csv"
        lines = metrics.read_text().splitlines(keepends=True)
        metrics.write_text("".join(lines + [line for line in lines[1:] if line.startswith("1,")]))

    found = check_run(doctored(run, tmp_path, double))
    assert any("more than once" in p for p in found.problems), found.problems


def test_a_broken_sha256_chain_is_found(run: Path, tmp_path: Path) -> None:
    def rechain(copy: Path) -> None:
        edit_round(copy, 1, lambda r: r.update({"started-from-sha256": "0" * 64}))

    found = check_run(doctored(run, tmp_path, rechain))
    assert found.problems == ["round 1 started from a model other than the one round 0 made"]


def test_an_extra_transition_is_found(run: Path, tmp_path: Path) -> None:
    def extra(copy: Path) -> None:
        edit_round(copy, 1, lambda r: r["replies"][0].update({"replay": r["replies"][0]["replay"] + 1}))

    found = check_run(doctored(run, tmp_path, extra))
    assert found.doubled_transitions == 1 and found.lost_transitions == 0
    assert any("transitions, its counted slots give" in p for p in found.problems), found.problems


def test_idle_slots_the_grid_did_not_count_are_found(run: Path, tmp_path: Path) -> None:
    def idle(copy: Path) -> None:
        edit_round(copy, 0, lambda r: r["replies"][1].update({"idle": [2] + [0] * (EPISODES - 1)}))

    found = check_run(doctored(run, tmp_path, idle))
    assert "episode 0: the replies count 2 idle slots, the grid 0" in found.problems, found.problems


def test_a_rewritten_round_file_a_twin_that_differs_and_a_traceback_are_found(run: Path, tmp_path: Path) -> None:
    seen = {"round-000.json": file_sha256(run / "server" / "round-000.json")}

    def rewrite(copy: Path) -> None:
        edit_round(copy, 0, lambda r: r["replies"][0]["sum"].__setitem__(0, r["replies"][0]["sum"][0] + 1.0))
        with (copy / "logs" / "grid.log").open("a") as log:
            log.write("Traceback (most recent call last):\n  File \"x.py\", line 1\nKeyError: 'boom'\n")

    copy = doctored(run, tmp_path, rewrite)
    found = check_run(copy, twin=run, seen=seen)
    assert "round-000.json was rewritten after it was first written" in found.problems
    assert any(p.startswith("round 0: EVs [0]' rewards differ") for p in found.problems), found.problems
    assert "grid.log: Traceback (KeyError: 'boom')" in found.problems
    assert "grid.log: Traceback (KeyError: 'boom')" not in check_run(copy, allow_traceback=["KeyError"]).problems


def test_a_reply_lost_after_its_round_finished_is_told_from_lost_transitions(run: Path, tmp_path: Path) -> None:
    """An EV that finished round 0 but whose reply the ServerApp never got (Flower's transfer under load):
    its state went on, so its round-1 reply holds both rounds' transitions, as the grid counted them."""
    def lose_reply(copy: Path) -> None:
        edit_round(copy, 0, lambda r: r.update({"replies": [x for x in r["replies"] if x["ev"] != 1]}))
        metrics = copy / "server" / "metrics.csv"
        lines = metrics.read_text().splitlines(keepends=True)
        header = lines[0].rstrip("\n").split(",")
        ev, rnd = header.index("ev"), header.index("round")
        metrics.write_text("".join([lines[0]] + [line for line in lines[1:]
                                                 if (line.split(",")[rnd], line.split(",")[ev]) != ("0", "1")]))

    found = check_run(doctored(run, tmp_path / "lost", lose_reply))
    assert found.ok and found.lost_replies == [[0, 1]], found.problems

    def and_a_transition_more(copy: Path) -> None:
        lose_reply(copy)
        edit_round(copy, 1, lambda r: [x.update({"replay": x["replay"] + 1}) for x in r["replies"] if x["ev"] == 1])

    found = check_run(doctored(run, tmp_path / "more", and_a_transition_more))
    assert found.doubled_transitions == 1 and found.lost_replies == [] and not found.ok, found.problems
