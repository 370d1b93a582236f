"""Long checks whose work starts with the suite's first test, in the background (`conftest`).

Some checks wait minutes for work whose result does not depend on what runs beside it: the README's
main job (about 4 minutes of a core for each seed, SEEDS; the same seed and one torch thread give the
same numbers) and a plain `pip install` into a fresh venv. That work starts as soon as the process that
runs the check's module (the xdist worker of the main group) starts its first test, at the lowest CPU
priority (nice 19, in a session and autogroup of its own: `lower_priority`): it takes the cores the rest
of the suite leaves idle (processes starting, deadlines waited out) and yields them to every other
test, whose timing is then what it is alone. The checks themselves run last and wait for what is left.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from repo_paths import REPO

# The main job's seeds: the README's command (seed 0) in the suite; FEDV2G_MAIN_JOB_SEEDS=0,1,2 checks the three
# the README's table gives (each run is about 4 minutes of a core, and the suite's time is bound by its CPU).
SEEDS = tuple(int(s) for s in os.environ.get("FEDV2G_MAIN_JOB_SEEDS", "0").split(","))


def lower_priority(nice: int) -> None:
    """This process at `nice`, in a session of its own whose autogroup is at `nice` too.

    Where the kernel schedules by autogroup (Linux's default, /proc/sys/kernel/sched_autogroup_enabled), a
    session's processes share one scheduling entity with nice 0's weight beside every other session's (the
    launcher's processes each start one) and every container's cgroup, whatever their own nice values: nice
    alone lowers a process only against its own session's."""
    with contextlib.suppress(OSError):  # already a session's leader
        os.setsid()
    os.nice(max(0, nice - os.nice(0)))
    with contextlib.suppress(OSError):  # no autogroups in this kernel
        Path("/proc/self/autogroup").write_text(str(nice))


def _lowest_priority() -> None:
    lower_priority(19)


@dataclass
class Job:
    """Background processes of one check, and the folder they write in."""

    base: Path
    procs: dict[object, tuple[Path, subprocess.Popen]] = field(default_factory=dict)

    def stop(self) -> None:
        for _, proc in self.procs.values():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)  # its session's group: pip's children too
            proc.wait()
        shutil.rmtree(self.base, ignore_errors=True)


def main_job() -> Job:
    """`fedv2g train --algo fedsac-discrete --profile quick-discrete --seed S` for each seed: procs[S] = (its output
    folder with train.log beside it, its process), on the prices shipped with the project (no folder named)."""
    env = {k: v for k, v in os.environ.items() if k != "FEDV2G_PRICE_DIR"}
    job = Job(Path(tempfile.mkdtemp(prefix="fedv2g-main-job-")))
    for seed in SEEDS:
        out = job.base / f"seed-{seed}" / "fedsac-discrete-quick"
        out.parent.mkdir(parents=True)
        cmd = [sys.executable, "-m", "fedv2g.cli", "train", "--algo", "fedsac-discrete", "--profile", "quick-discrete",
               "--seed", str(seed), "--out", str(out), "--no-progress"]
        with (out.parent / "train.log").open("w") as log:
            job.procs[seed] = out, subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT,
                                                    preexec_fn=_lowest_priority)
    return job


def plain_env(home: Path) -> dict[str, str]:
    """A user's environment for the venv at `home`: not the project's .venv, not /usr/local/bin's ipopt."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{home / 'bin'}:/usr/bin:/bin"
    return env


def plain_install() -> Job:
    """`pip install <repo>` into a fresh venv: procs["pip"] = (the venv, pip's process; its output in
    pip.log beside the venv). The same torch as the project's .venv (pyproject pins it), from pip's
    wheel folders where set."""
    job = Job(Path(tempfile.mkdtemp(prefix="fedv2g-plain-install-")))
    home = job.base / "venv"
    script = f'"{sys.executable}" -m venv "{home}" && "{home}/bin/python" -m pip install -q "{REPO}"'
    with (job.base / "pip.log").open("w") as log:
        job.procs["pip"] = home, subprocess.Popen(["bash", "-c", script], env=plain_env(home), stdout=log,
                                                  stderr=subprocess.STDOUT, preexec_fn=_lowest_priority)
    return job


# The check module -> the work it waits for.
JOBS: dict[str, Callable[[], Job]] = {"test_fedv2g_main_job": main_job, "test_deploy_install": plain_install}
KEY = pytest.StashKey[dict[str, Job]]()  # the session's jobs, by check module (conftest starts them)
