"""A distributed run's global model (the ServerApp's `global-round-NNN.npz`) as a fleet agent.

So that `fedv2g evaluate` gives Table I for a run of `fedv2g launch`, `flwr run .` or Docker
Compose as it does for the local engine's checkpoints. The ServerApp writes, beside each round's
global arrays, the run config it ran with (`run-config.json`): fleet size, algorithm, seed, batch,
temperature and the price source, everything needed to rebuild each EV's agent and the world.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from client.agents import BatchedAgent, make_agent
from client.agents.config import run_agent_config
from common.algorithms import algorithm
from common.run_spec import RUN_CONFIG_FILE, RunSpec
from common.saved_run_config import saved_spec


def is_global_round(path: Path) -> bool:
    return path.suffix == ".npz" and path.name.startswith("global-round-")


def agent_from_global_round(path: str | Path, device: str = "cpu") -> tuple[BatchedAgent, RunSpec]:
    """(fleet agent, the run's spec) of a federated run's global model after one round.

    Every EV gets the global actor and critics (what each EV starts its next round from); the
    temperature and target critics are not part of the global model and are not needed to act.
    ValueError naming what is missing or does not fit.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"global model {path} does not exist")
    record = path.parent / RUN_CONFIG_FILE
    if not record.is_file():
        raise ValueError(f"{path}: no {RUN_CONFIG_FILE} beside it (the ServerApp writes one per run), so the fleet "
                         "and world it was trained for are unknown")
    cfg = saved_spec(json.loads(record.read_text()))
    if not algorithm(cfg.algo).federated:
        raise ValueError(f"{path}: a {cfg.algo} run has no global model (its EVs are not averaged); their own "
                         f"weights are in the run's state-dir {cfg.state_dir}")
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path} is not a global model file: {exc}") from None
    if not arrays:
        raise ValueError(f"{path} holds no arrays")
    # built as every EV of the run built its agent (common.task)
    agent = make_agent(run_agent_config(cfg), list(range(cfg.num_evs)), cfg.seed, device)
    if any(a.shape[:1] != (1,) for a in arrays.values()):
        raise ValueError(f"{path}: arrays must hold one model (a leading axis of 1), got shapes "
                         f"{ {k: a.shape for k, a in arrays.items()} }")
    agent.set_federated_arrays({k: np.repeat(a, cfg.num_evs, axis=0) for k, a in arrays.items()}, sync_targets=True)
    return agent, cfg
