"""The fault schedule's short form (bench.chaos on the distributed tests' small run): the SuperLink killed
mid-round and the run resumed; in the next round the grid killed while a late EV catches up, the grid killed
again mid-episode in the replayed round, and then the ServerApp killed, after those restarts, and the run
resumed again. Every fault lands in its phase and takes its path (the launcher exits naming the dead process,
the same command with `--resume` continues), every invariant of fedv2g.run_check holds (no round file
rewritten, no process left, each recovery within its bound), and the run ends with the suite's reference
launch's model and rewards, bit for bit (each grid kill replays the whole round, late EV included; a resume
runs the killed round again from the checkpoint before it). The run's folder is then continued only by
`--resume` with its own settings."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from distributed_helpers import EPISODES, EVS, REPO, ROUNDS, SETTINGS, launch_cmd

from bench import chaos
from common.run_config_text import parse_run_config_text, run_config_text

pytestmark = pytest.mark.slow  # real processes: outside the fast lane

# The reference launch's settings, with a slot deadline short enough that an EV stopped past it costs the
# test seconds, and long enough that no running EV misses one on a loaded machine.
LATE_DEADLINE_S = 20
SHORT_FORM = [  # each fault after the one before it has landed
    {"kind": "superlink-kill", "round": 0, "episode": EPISODES - 1, "slot": chaos.SLOTS},
    {"kind": "grid-kill-late", "round": 1, "episode": 0, "slot": 4, "ev": 1},
    {"kind": "grid-kill-mid", "round": 1, "episode": 1, "slot": 12},  # in the replay of the round
    {"kind": "serverapp-kill", "round": 1, "episode": EPISODES - 1, "slot": chaos.SLOTS},  # after those restarts
]


@pytest.fixture(scope="module")
def short_form(reference_launch, tmp_path_factory) -> tuple[dict, int, Path]:
    """The short form's report, the supervisor's exit code and the run's folder. The reference launch runs
    beside it (its numbers do not depend on timing: its deadlines are far above any wait) and is compared
    with it once both have ended."""
    base = tmp_path_factory.mktemp("chaos")
    plan = base / "plan.json"
    plan.write_text(json.dumps({"seed": 0, "evs": EVS, "rounds": ROUNDS, "episodes": EPISODES,
                                "transparent": False, "faults": SHORT_FORM}))
    settings = run_config_text({**parse_run_config_text(SETTINGS), "slot-deadline-s": LATE_DEADLINE_S})
    out = base / "chaos"
    code = chaos.main(["--replay", str(plan), "--run-config", settings, "--out", str(out)])
    chaos.recheck(out / "chaos-report.json", reference_launch.done())
    return json.loads((out / "chaos-report.json").read_text()), code, out / "run"


def test_combined_faults_end_with_the_reference_launchs_model(short_form) -> None:
    report, code, _ = short_form
    faults = {f["kind"]: f for f in report["faults"]}
    assert report["landed"] == report["took_path"] == len(SHORT_FORM), report["faults"]
    assert faults["grid-kill-late"]["landed"]["late_slots"], faults["grid-kill-late"]
    for kind in chaos.RESUMED:  # the launcher exited 2 naming what died, and the resume went on
        assert faults[kind]["landed"]["path"]["found"]["launcher_named_it"], faults[kind]["landed"]
    assert report["launches"] == 3 and report["rounds_completed"] == ROUNDS
    assert report["problems"] == [] and report["twin_problems"] == [] and report["left"] == []
    assert report["lost_transitions"] == report["doubled_transitions"] == 0 and report["recovery_over_bound"] == []
    assert code == 0


def test_a_folder_that_holds_a_run_is_continued_only_by_resume_with_its_settings(short_form) -> None:
    out = short_form[2]
    files = {p: p.stat().st_mtime_ns for p in (out / "server").iterdir()}
    again = subprocess.run(launch_cmd(out), cwd=REPO, capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and "already holds a run; pass resume" in again.stderr, again.stderr[-2000:]
    other = subprocess.run(launch_cmd(out, "--resume", "--seed", "1"), cwd=REPO, capture_output=True, text=True,
                           timeout=300)
    assert other.returncode == 2, other.stderr[-2000:]
    assert "with other settings: seed = 0 in the run, 1 now" in other.stderr, other.stderr[-2000:]
    assert {p: p.stat().st_mtime_ns for p in (out / "server").iterdir()} == files  # nothing started, nothing written
