"""The fault schedule's short form (bench.chaos on the distributed tests' small run): a grid killed while
a late EV catches up, the grid killed again in the replayed round, the SuperLink killed mid-round and the
run resumed. Every fault lands in its phase and takes its path, every invariant of fedv2g.run_check holds,
and the run ends with the suite's reference launch's model and rewards, bit for bit (each grid kill
replays the whole round, late EV included; the resume runs the killed round again from its checkpoint)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from distributed_helpers import EPISODES, EVS, ROUNDS, SETTINGS

from bench import chaos
from common.run_config_text import parse_run_config_text, run_config_text

pytestmark = pytest.mark.slow  # real processes: outside the fast lane

# The reference launch's settings, with a slot deadline short enough that an EV stopped past it costs the
# test seconds, and long enough that no running EV misses one on a loaded machine.
LATE_DEADLINE_S = 20
SHORT_FORM = [
    {"kind": "grid-kill-late", "round": 0, "episode": 0, "slot": 4, "ev": 1},
    {"kind": "grid-kill-mid", "round": 0, "episode": 0, "slot": 12},  # in the replay of the same episode
    {"kind": "superlink-kill", "round": 1, "episode": EPISODES - 1, "slot": chaos.SLOTS},
]


def test_combined_faults_end_with_the_reference_launchs_model(reference_launch, tmp_path: Path) -> None:
    # The reference launch runs beside this one (its numbers do not depend on timing: its deadlines are far
    # above any wait) and is compared with it once both have ended.
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"seed": 0, "evs": EVS, "rounds": ROUNDS, "episodes": EPISODES,
                                "transparent": False, "faults": SHORT_FORM}))
    settings = run_config_text({**parse_run_config_text(SETTINGS), "slot-deadline-s": LATE_DEADLINE_S})
    out = tmp_path / "chaos"
    code = chaos.main(["--replay", str(plan), "--run-config", settings, "--out", str(out)])
    chaos.recheck(out / "chaos-report.json", reference_launch.done())
    report = json.loads((out / "chaos-report.json").read_text())
    faults = {f["kind"]: f for f in report["faults"]}
    assert report["landed"] == report["took_path"] == len(SHORT_FORM), report["faults"]
    assert faults["grid-kill-late"]["landed"]["late_slots"], faults["grid-kill-late"]
    assert report["launches"] == 2 and report["rounds_completed"] == ROUNDS
    assert report["problems"] == [] and report["twin_problems"] == [] and report["left"] == []
    assert report["lost_transitions"] == report["doubled_transitions"] == 0 and report["recovery_over_bound"] == []
    assert code == 0
