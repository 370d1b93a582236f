"""What the distributed-run tests share: the small run they all use and the local engine's run of it
(the processes a launch left on the machine: common.processes.processes_of_folder)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from repo_paths import REPO

from common.ev_world.config import EVWorldConfig

EVS, ROUNDS, EPISODES = 3, 2, 2
LOOP = {"learning_starts": 24, "gradient_steps": 2}
BATCH = 16


# The small run's settings on the launcher's command line. The deadlines are far above any wait an EV
# of these runs needs on a loaded machine, so that no EV is counted idle and every run of it computes
# the same rounds, bit for bit (FedAvg averages in EV order; each EV trains on one thread).
SETTINGS = (f"gradient-steps={LOOP['gradient_steps']} learning-starts={LOOP['learning_starts']} "
            f"batch-size={BATCH} first-slot-deadline-s=600 slot-deadline-s=60")


def launch_cmd(out: Path, *flags: str) -> list[str]:
    """`fedv2g launch --local` of the small run into `out`, a process of its own (as a user starts it;
    several can run at once, as a launch owns its process's signal handlers)."""
    return [sys.executable, "-m", "fedv2g", "launch", "--local", "--num-evs", str(EVS), "--num-server-rounds",
            str(ROUNDS), "--episodes-per-round", str(EPISODES), "--run-config", SETTINGS, "--out", str(out), *flags]


class ReferenceLaunch:
    """The small run launched once, uninterrupted and slot by slot, for every test that compares with
    it (conftest's `reference_launch`): started when first asked for, read when it has ended."""

    def __init__(self, out: Path) -> None:
        self.out = out
        # below the tests' own priority: it runs beside runs whose timing matters (the fault schedule's)
        self.proc = subprocess.Popen(launch_cmd(out), cwd=REPO, stderr=subprocess.PIPE, text=True,
                                     preexec_fn=lambda: os.nice(10))
        self._stderr: str | None = None

    def done(self, timeout_s: float = 900) -> Path:
        """Its folder, once it has ended; AssertionError with its error output if it failed."""
        if self._stderr is None:
            _, self._stderr = self.proc.communicate(timeout=timeout_s)
        assert self.proc.returncode == 0, self._stderr[-3000:]
        return self.out


def local_rewards(folder: Path, algo: str = "fedsac") -> np.ndarray:
    """The local engine's per-episode rewards (mean over EVs) of the small run: `algo` (fedsac), seed 0, EVS
    EVs, ROUNDS rounds of EPISODES episodes, the default world. Its run is the one `launch_cmd` launches
    (with `--algo algo`), as the launcher reads that command line (fedv2g.commands.launch.run_of)."""
    from fedv2g.cli import build_parser
    from fedv2g.commands.launch import run_of
    from fedv2g.engine import LocalEngine

    cfg = run_of(build_parser().parse_args(launch_cmd(folder / "distributed", "--algo", algo)[3:]))
    assert (cfg.algo, cfg.seed, cfg.num_evs, cfg.num_server_rounds, cfg.episodes_per_round, cfg.world) == (
        algo, 0, EVS, ROUNDS, EPISODES, EVWorldConfig())
    assert (cfg.gradient_steps, cfg.learning_starts, cfg.batch_size) == (
        LOOP["gradient_steps"], LOOP["learning_starts"], BATCH)
    LocalEngine(cfg, folder / "local", progress=False).train()
    with (folder / "local" / "metrics.csv").open() as f:
        return np.array([float(r["sum"]) for r in csv.DictReader(f)])
