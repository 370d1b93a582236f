"""The processes a launcher started, children included, found and stopped by /proc (Linux).

Flower's processes start processes of their own in new sessions (a SuperLink's ServerApp, a
SuperNode's SuperExec and ClientApps), so signalling the process groups a launcher created does
not reach them; they end by themselves when they notice their parent is gone, seconds later.
`stop_tree` signals every descendant too, recorded before the first signal (a child whose parent
dies is re-parented and could not be found afterwards).
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Sequence
from pathlib import Path


def _stat(pid: int | str) -> list[str] | None:
    """/proc/PID/stat's fields after the command name (state first); None for a gone process."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def start_time(pid: int) -> str | None:
    """A live (not zombie) process's start time, so that a reused pid is told apart."""
    fields = _stat(pid)
    return fields[19] if fields and fields[0] != "Z" else None


def process_tree(leaders: Sequence[int]) -> dict[int, str]:
    """pid -> start time of the leaders, their descendants and the members of their process groups."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        fields = _stat(entry.name) if entry.name.isdigit() else None
        if fields:
            children.setdefault(int(fields[1]), []).append(int(entry.name))
            if int(fields[2]) in leaders:  # a group member whose parent has gone
                children.setdefault(int(fields[2]), []).append(int(entry.name))
    out: dict[int, str] = {}
    todo = list(leaders)
    while todo:
        pid = todo.pop()
        started = start_time(pid)
        if started is not None and pid not in out:
            out[pid] = started
            todo += children.get(pid, [])
    return out


def stop_tree(leaders: Sequence[int], grace_s: float = 10.0) -> None:
    """SIGTERM the leaders' groups and every process of their trees, then SIGKILL what outlives `grace_s`."""
    tree = process_tree(leaders)
    for sig, grace in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 5.0)):
        for leader in leaders:
            if start_time(leader) == tree.get(leader):  # still ours: the group is too
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(leader, sig)
        for pid, started in tree.items():
            if start_time(pid) == started:  # not a new process that reuses the pid
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(pid, sig)
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and any(start_time(pid) == s for pid, s in tree.items()):
            time.sleep(0.1)
        if not any(start_time(pid) == s for pid, s in tree.items()):
            return
