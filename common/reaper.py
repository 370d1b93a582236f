"""Stop what a process started once that process is gone, however it went.

`flwr stop` ends a run by killing its ServerApp's process (in the Simulation Engine, the
`flwr-simulation` process that also drives Ray) without a chance to clean up: the grid service it
spawned, Ray's raylet, agents and ClientApp actors would outlive it. The ServerApp starts this
watcher in a session of its own; it records the ServerApp process's tree every second and, once that
process has ended, stops every recorded process still running (common.processes.stop_tree).
`python -m common.reaper PID` watches process PID.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

from common.processes import process_tree, start_time, stop_tree

POLL_S = 1.0


def watch(parent: int, poll_s: float = POLL_S) -> list[int]:
    """Wait until `parent` has ended, then stop its recorded descendants; returns the pids it stopped."""
    born = start_time(parent)
    known: dict[int, str] = {}
    while born is not None and start_time(parent) == born:
        known.update(process_tree([parent]))
        time.sleep(poll_s)
    alive = [pid for pid, started in known.items()
             if pid not in (parent, os.getpid()) and start_time(pid) == started]
    if alive:
        stop_tree(alive)
    return alive


def start_reaper(parent: int) -> subprocess.Popen:
    """`python -m common.reaper parent` in a session of its own (a signal to the parent's group spares it)."""
    return subprocess.Popen([sys.executable, "-m", "common.reaper", str(parent)], start_new_session=True,
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


if __name__ == "__main__":
    watch(int(sys.argv[1]))
