"""A run whose SuperLink or ServerApp is killed (SIGKILL) between rounds, resumed: it ends bit for bit
where an uninterrupted run ends.

Real processes, each launch through the CLI (`fedv2g launch --local`, a process of its own, as a user
starts it). A run of 2 rounds is killed as soon as round 0's checkpoint is written; the launcher must
exit within a bounded time with an error naming what died, and leave no process behind. The same
command with `--resume` must then leave round 0's checkpoint as it was (neither rewritten nor changed)
and end with a global model whose every array has the sha256 of the uninterrupted run's, and with the
same rewards. Two uninterrupted runs are bit-identical: FedAvg averages in EV order, and each EV
trains on one thread from its own saved state. The deadlines are raised far above any wait an EV of
these runs needs on a loaded machine, so that no EV is counted idle in a slot and every run computes
the same rounds (distributed_helpers.SETTINGS); the two killed runs then go at once, and the
uninterrupted one is the session's reference launch, which the equivalence test also reads (and which
equals the local engine's run: test_distributed_equivalence). A folder that holds a run is continued
only with `--resume` and the run's own settings.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from distributed_helpers import EPISODES, EVS, REPO, ROUNDS, launch_cmd

from common.processes import process_tree, processes_of_folder, start_time
from fedv2g.loopback_launcher import command_line
from fedv2g.run_check import KILLED_PARENT, check_run
from server.checkpoints import arrays_sha256

pytestmark = pytest.mark.slow  # real processes or whole runs: outside the fast lane

# The launcher's exit after a kill: measured 1-5 s alone, up to 30 s beside the other runs on a loaded
# machine (`flwr ls`, the stop); an exit left to Flower's heartbeat check comes after about a minute.
EXIT_BOUND_S = 90.0
VICTIMS = {  # the process killed -> the launcher's error
    "superlink": ("flower-superlink", "flower-superlink was killed by SIGKILL (pid {pid}) during the run"),
    "serverapp": ("flwr-serverapp",
                  "the ServerApp (flwr-serverapp, pid {pid}) ended but the SuperLink has the run running"),
}


def launcher(out: Path, *flags: str) -> subprocess.Popen:
    return subprocess.Popen(launch_cmd(out, *flags), cwd=REPO, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, timeout_s: float) -> tuple[int, str]:
    """(exit code, stderr) of a launcher; it is stopped, and the test fails, if it outlives `timeout_s`."""
    try:
        _, stderr = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # the launcher stops what it started on SIGINT
        _, stderr = proc.communicate(timeout=60)
        pytest.fail(f"the launcher ran past {timeout_s:g} s: {stderr[-2000:]}")
    return proc.returncode, stderr


def array_digests(path: Path) -> dict[str, str]:
    """name -> sha256 of each array's dtype, shape and bytes."""
    with np.load(path) as data:
        return {k: hashlib.sha256(f"{data[k].dtype.str}{data[k].shape}".encode()
                                  + np.ascontiguousarray(data[k]).tobytes()).hexdigest() for k in data.files}


def final_round(out: Path) -> tuple[dict[str, str], list[list[float]]]:
    """The last round's global model (array digests) and its replies' per-episode rewards, in EV order."""
    replies = json.loads((out / "server" / f"round-{ROUNDS - 1:03d}.json").read_text())["replies"]
    assert [r["ev"] for r in replies] == list(range(EVS))
    return array_digests(out / "server" / f"global-round-{ROUNDS - 1:03d}.npz"), [r["sum"] for r in replies]


@dataclass
class Killed:
    """A run killed after round 0 and resumed: what the killed launch did, and what the resumed one left."""

    out: Path
    victim_pid: int
    rc: int
    stderr: str
    exit_s: float  # from the kill to the launcher's exit
    survivors: list[tuple[int, str]]  # processes of the run alive after that exit
    checkpoints: list[str]  # the global models saved when it had exited
    checkpoint_kept: bool  # round 0's files not written again by the resumed run, its arrays unchanged
    resumed_rc: int
    resumed_stderr: str


def kill_after_round_0_and_resume(out: Path, victim: str) -> Killed:
    proc = launcher(out)
    deadline = time.monotonic() + 600
    while not (out / "server" / "global-round-000.npz").exists():  # written last, whole (renamed into place)
        assert proc.poll() is None and time.monotonic() < deadline, finish(proc, 60)[1][-2000:]
        time.sleep(0.05)
    tree = process_tree([proc.pid])
    pids = [pid for pid in tree if victim in command_line(pid)]
    assert len(pids) == 1, {pid: command_line(pid) for pid in tree}
    os.kill(pids[0], signal.SIGKILL)
    killed_at = time.monotonic()
    rc, stderr = finish(proc, 300)
    exit_s = time.monotonic() - killed_at
    survivors = [(pid, command_line(pid)) for pid, started in tree.items() if start_time(pid) == started]
    survivors += processes_of_folder(out.resolve())  # also those started after the snapshot (round 1's ClientApps)

    def checkpoint() -> tuple[dict[str, int], dict[str, str]]:
        files = {p.name: p.stat().st_mtime_ns for p in (out / "server").glob("*round-000.*")}
        return files, array_digests(out / "server" / "global-round-000.npz")

    saved = sorted(p.name for p in (out / "server").glob("global-round-*.npz"))
    before = checkpoint()
    resumed_rc, resumed_stderr = finish(launcher(out, "--resume"), 900)
    return Killed(out, pids[0], rc, stderr, exit_s, survivors, saved, checkpoint() == before, resumed_rc,
                  resumed_stderr)


@pytest.fixture(scope="module")
def runs(tmp_path_factory, reference_launch) -> tuple[Path, dict[str, Killed]]:
    """The uninterrupted run's folder (the session's reference launch, shared with the equivalence
    test), and each victim's killed-and-resumed run, the two at once."""
    with ThreadPoolExecutor(len(VICTIMS)) as pool:
        killed = {name: pool.submit(kill_after_round_0_and_resume, tmp_path_factory.mktemp(name), process)
                  for name, (process, _) in VICTIMS.items()}
        return reference_launch.done(), {name: future.result() for name, future in killed.items()}


@pytest.mark.parametrize("victim", list(VICTIMS))
def test_launcher_exits_naming_the_killed_process_and_leaves_none(runs, victim):
    killed = runs[1][victim]
    assert killed.rc == 2 and VICTIMS[victim][1].format(pid=killed.victim_pid) in killed.stderr, killed.stderr[-2000:]
    assert killed.exit_s < EXIT_BOUND_S, f"the launcher took {killed.exit_s:.1f} s to exit"
    assert killed.survivors == []
    assert killed.checkpoints == ["global-round-000.npz"]  # killed before round 1 ended
    print(f"{victim}: the launcher exited {killed.exit_s:.1f} s after the kill")


@pytest.mark.parametrize("victim", list(VICTIMS))
def test_resumed_run_ends_with_the_uninterrupted_runs_model(runs, victim):
    reference, killed = runs[0], runs[1][victim]
    assert killed.resumed_rc == 0, killed.resumed_stderr[-2000:]
    assert killed.checkpoint_kept  # round 1 started from round 0's checkpoint as the killed run wrote it
    with (killed.out / "server" / "metrics.csv").open() as f:
        rounds = [int(r["round"]) for r in csv.DictReader(f)]
    # round 1 ran once; round 0 was not run again, and its rows are there (rebuilt from its round file on resume)
    assert rounds == [0] * (EVS * EPISODES) + [1] * (EVS * EPISODES), rounds
    # what round 1 was sent is the checkpoint, as the ServerApp records it
    with np.load(killed.out / "server" / "global-round-000.npz") as data:
        checkpoint = arrays_sha256({k: data[k] for k in data.files})
    assert json.loads((killed.out / "server" / "round-001.json").read_text())["started-from-sha256"] == checkpoint
    (model, rewards), (expected, expected_rewards) = final_round(killed.out), final_round(reference)
    assert len(model) == len(expected) > 0
    assert model == expected, [k for k in model if model[k] != expected.get(k)]  # every array, bit for bit
    assert rewards == expected_rewards  # and round 1's episodes, exactly
    for k in range(EVS):  # each EV went on from its own state of round 0
        assert sorted(p.name for p in (killed.out / "ev-state" / f"ev-{k}").iterdir()) == ["round-000.pt",
                                                                                              "round-001.pt"]
    print(f"{victim}: the resumed run's final model equals the uninterrupted run's in all {len(model)} arrays")
    # and every invariant of fedv2g.run_check holds, the uninterrupted run as its twin
    found = check_run(killed.out, twin=reference,  # and the killed SuperLink's SuperExec may meet the stop's SIGTERM
                      allow_traceback=[KILLED_PARENT] if victim == "superlink" else [])
    assert found.ok and found.rounds_completed == ROUNDS, found.problems


def test_a_folder_that_holds_a_run_is_continued_only_by_resume_with_its_settings(runs):
    out = runs[1]["serverapp"].out
    files = {p: p.stat().st_mtime_ns for p in (out / "server").iterdir()}
    again = subprocess.run(launch_cmd(out), cwd=REPO, capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and "already holds a run; pass resume" in again.stderr, again.stderr[-2000:]
    other = subprocess.run(launch_cmd(out, "--resume", "--seed", "1"), cwd=REPO, capture_output=True, text=True,
                           timeout=300)
    assert other.returncode == 2, other.stderr[-2000:]
    assert "with other settings: seed = 0 in the run, 1 now" in other.stderr, other.stderr[-2000:]
    assert {p: p.stat().st_mtime_ns for p in (out / "server").iterdir()} == files  # nothing started, nothing written
