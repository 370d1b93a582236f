"""common.processes.stop_tree on real processes: a tree like Flower's (a leader whose SIGTERM handler stops
a child it started in a session of its own) ends with each process signalled once, and what ignores
SIGTERM is killed."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from common.processes import process_tree, start_time, stop_tree

# A process that counts the SIGTERMs it is sent into a file, taking `work` seconds to handle the first (a
# graceful exit), and, as a leader, starts one like itself in a new session and stops it on SIGTERM.
PROGRAM = """
import os, signal, subprocess, sys, time
name, out, work, lead = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4] == "lead"
count = 0
child = None
if lead:
    child = subprocess.Popen([sys.executable, __file__, "child", out, sys.argv[3], "no"], start_new_session=True)
def note():
    with open(os.path.join(out, name), "w") as f:
        f.write(str(count))
def on_term(*_):
    global count
    count += 1
    note()
    if count == 1:
        if child is not None:
            child.terminate()
            child.wait()
        time.sleep(work)
        sys.exit(0)
signal.signal(signal.SIGTERM, on_term)
open(os.path.join(out, name + ".up"), "w").close()
while True:
    time.sleep(0.01)
"""


def start(tmp_path: Path, work_s: float) -> subprocess.Popen:
    program = tmp_path / "counted.py"
    program.write_text(PROGRAM)
    proc = subprocess.Popen([sys.executable, str(program), "leader", str(tmp_path), str(work_s), "lead"],
                            start_new_session=True)
    deadline = time.monotonic() + 30
    while not all((tmp_path / f"{name}.up").exists() for name in ("leader", "child")):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    return proc


def test_each_process_of_a_tree_is_sent_sigterm_once(tmp_path):
    proc = start(tmp_path, work_s=0.5)
    tree = process_tree([proc.pid])
    assert len(tree) == 2, tree  # the leader and its child in a session of its own
    stop_tree([proc.pid])
    assert proc.wait(5) == 0
    assert not any(start_time(pid) == started for pid, started in tree.items())
    # a second SIGTERM inside the handler of the first is what Python reports as a race condition
    assert (tmp_path / "leader").read_text() == "1" and (tmp_path / "child").read_text() == "1"


def test_a_process_that_outlives_the_grace_is_killed(tmp_path):
    proc = start(tmp_path, work_s=60.0)
    began = time.monotonic()
    stop_tree([proc.pid], grace_s=1.0, settle_s=0.5)
    assert proc.wait(5) < 0 and time.monotonic() - began < 10
