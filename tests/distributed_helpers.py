"""What the distributed-run tests share: the small run they all use and the local engine's run of it,
and the processes a launch left on the machine."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from common.ev_config import EVWorldConfig
from common.run_config import FlowerRunConfig

EVS, ROUNDS, EPISODES = 3, 2, 2
LOOP = {"learning_starts": 24, "gradient_steps_per_episode": 2}
BATCH = 16
# The distributed run's agent settings (its run config's defaults), given to the local engine too
DEFAULTS = FlowerRunConfig()
AGENT = {"batch_size": BATCH, "gamma": DEFAULTS.gamma, "idle_band": DEFAULTS.idle_band,
         "init_alpha": DEFAULTS.init_alpha}


def local_rewards(folder: Path) -> np.ndarray:
    """The local engine's per-episode rewards (mean over EVs) of the small run: fedsac, seed 0, EVS EVs,
    ROUNDS rounds of EPISODES episodes, the default world."""
    from fedv2g.engine import LocalEngine, TrainConfig

    base = EVWorldConfig()
    world = base.model_copy(update={"fleet": base.fleet.model_copy(update={"n_evs": EVS})})
    cfg = TrainConfig(algo="fedsac", seed=0, rounds=ROUNDS, episodes_per_round=EPISODES, loop=LOOP,
                      agent=AGENT, world=world)
    LocalEngine(cfg, folder / "local", progress=False).train()
    with (folder / "local" / "metrics.csv").open() as f:
        return np.array([float(r["sum"]) for r in csv.DictReader(f)])


def processes_of_run(out: Path) -> list[tuple[int, str]]:
    """Live processes that belong to a launch in `out`: its folder is on their command line (grid's
    secret, SuperLink's database) or is their working directory (SuperNodes and their children)."""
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
