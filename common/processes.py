"""The processes a launcher started, children included, found and stopped by /proc (Linux).

Flower's processes start processes of their own in new sessions (a SuperLink's ServerApp, a
SuperNode's SuperExec and ClientApps), so signalling the process groups a launcher created does
not reach them; they end by themselves when they notice their parent is gone, seconds later.
`stop_tree` signals every descendant too, recorded before the first signal (a child whose parent
dies is re-parented and could not be found afterwards).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO

log = logging.getLogger("fedv2g.processes")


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


def stop_tree(leaders: Sequence[int], grace_s: float = 10.0, settle_s: float = 3.0,
              descendants: Sequence[int] = ()) -> None:
    """SIGTERM the leaders' groups, then the rest of their trees, then SIGKILL what outlives `grace_s`.

    Each process is sent SIGTERM once, and a descendant (of a leader's tree, or one of `descendants`:
    processes the caller saw its leaders start, perhaps re-parented since) only `settle_s` after the
    leaders, if it is still running then. Flower's processes stop their own children (a SuperLink
    terminates its SuperExec; a SuperExec whose parent died raises SIGINT in itself), and a second
    signal that arrives while Python runs the first one's handler, after the handler put the default
    back, is printed as a traceback ("Signal 15 ignored due to race condition") instead of ending it.
    """
    tree = process_tree([*leaders, *descendants])

    def alive(pid: int) -> bool:
        return start_time(pid) == tree.get(pid)  # not a new process that reuses the pid

    def wait(seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and any(alive(pid) for pid in tree):
            time.sleep(0.1)
        return not any(alive(pid) for pid in tree)

    groups, signalled = set(), set()
    for leader in leaders:
        if not alive(leader):
            continue
        with contextlib.suppress(ProcessLookupError, PermissionError):
            try:
                os.killpg(leader, signal.SIGTERM)  # still ours: the group is too
                groups.add(leader)
            except ProcessLookupError:  # not a group's leader
                os.kill(leader, signal.SIGTERM)
                signalled.add(leader)
    if wait(settle_s):
        return
    for pid in tree:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            if alive(pid) and pid not in signalled and os.getpgid(pid) not in groups:
                os.kill(pid, signal.SIGTERM)
    if wait(max(grace_s - settle_s, 0.0)):
        return
    for leader in groups:  # members that joined a group after the tree was recorded too
        if alive(leader):  # still ours: the group is too
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(leader, signal.SIGKILL)
    for pid in tree:
        if alive(pid):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)
    wait(5.0)


class Restarting:
    """A service process started again whenever it dies before `stop()` (the grid a launcher or the
    ServerApp started: its EVs replay their round on the new one, client.rounds).

    `cmd` starts it the first time, `restart_cmd` every later time (a grid that opens at a round's
    first episode); at most `max_restarts` restarts, `backoff_s` after each death; `given_up` once it
    is left down. Output goes to `log` (an open file); `restarts` counts them. A context manager that
    stops it on exit.
    """

    def __init__(self, cmd: Sequence[str], restart_cmd: Sequence[str], log: IO[str], *, name: str = "service",
                 env: dict[str, str] | None = None, max_restarts: int = 5, backoff_s: float = 1.0) -> None:
        self.name, self.log, self.env, self.max_restarts, self.backoff_s = name, log, env, max_restarts, backoff_s
        self.restart_cmd = list(restart_cmd)
        self.restarts = 0
        self.given_up = False
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self.proc = self._start(list(cmd))
        self._watch = threading.Thread(target=self._keep, name=f"restart-{name}", daemon=True)
        self._watch.start()

    def _start(self, cmd: list[str]) -> subprocess.Popen:
        return subprocess.Popen(cmd, start_new_session=True, stdout=self.log, stderr=subprocess.STDOUT, env=self.env)

    def _keep(self) -> None:
        while True:
            code = self.proc.wait()
            if self._stopping.wait(self.backoff_s):
                return
            with self._lock:
                if self._stopping.is_set():
                    return
                if self.restarts >= self.max_restarts:
                    log.error("%s %s and was restarted %d times already: left down", self.name, ended(code),
                              self.restarts)
                    self.given_up = True
                    return
                self.restarts += 1
                log.warning("%s %s; restart %d of %d", self.name, ended(code), self.restarts, self.max_restarts)
                self.proc = self._start(self.restart_cmd)

    def stop(self) -> None:
        """Stop it for good (its whole process tree), whatever state it is in."""
        with self._lock:
            self._stopping.set()
            proc = self.proc
        stop_tree([proc.pid])
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(5)
        self._watch.join(5)

    def __enter__(self) -> Restarting:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def ended(code: int | None) -> str:
    """How a process ended, from its exit code (negative: the signal that killed it)."""
    if code is not None and code < 0:
        return f"was killed by {signal.Signals(-code).name}"
    return f"exited with code {code}"


def processes_of_folder(out: Path) -> list[tuple[int, str]]:
    """Live processes that belong to a run in the folder `out` (absolute): the folder is on their command line
    (a launch's grid secret, SuperLink database) or is their working directory (SuperNodes and their
    children). (pid, command line) each; this process and zombies are left out."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            cwd = os.readlink(entry / "cwd")
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, ProcessLookupError):
            continue
        if state != "Z" and (str(out) in cmd or cwd == str(out) or cwd.startswith(f"{out}/")):
            found.append((int(entry.name), cmd))
    return found
