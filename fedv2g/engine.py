"""The fast local engine: the 30-EV fleet, its agents and FedAvg in one process (`fedv2g train`).

Reads top to bottom as Algorithm 2: for each round, every EV trains for `episodes_per_round`
episodes (Algorithm 1, all EVs stepping together on one grid), then, for `fedsac`, the server
averages actor and critics (common.fedavg, the same function the Flower server calls) and
broadcasts them back. One checkpoint per round; `resume` continues from the last one and ends
exactly where an uninterrupted run ends (every random draw is keyed by run seed, episode and EV).
"""

from __future__ import annotations

import csv
import importlib.util
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from client.agents import BatchedAgent, make_agent
from client.agents.config import run_agent_config
from client.envs.fleet_env import FleetEnv
from client.envs.grid_link import InProcessGridLink
from client.training import EpisodeMetrics, LoopConfig, first_global_model, run_episode
from common import task
from common.algorithms import algorithm
from common.ev_world.drivers import Carry
from common.fedavg import fedavg_agent_axis
from common.files import numbered_files, replacing
from common.run_spec import RunSpec
from common.saved_run_config import from_train_config, saved_run_config, saved_spec
from common.tracking import WandbRun, add_scalars, tensorboard

CHECKPOINT_FORMAT = 2  # 2: the run's RunSpec under "run_spec"; 1 (read too): the earlier "train_config" layout
METRIC_FIELDS = ("round", "episode", "date", "sum", "power", "anxiety", "grid", "learn", "g_mean_mw", "g_std_mw",
                 "v_min_pu", "seconds")


class LocalEngine:
    """The fleet, its batched agent and the run's files under `out_dir`."""

    def __init__(self, config: RunSpec, out_dir: Path, *, progress: bool = True, wandb: str = "off"):
        """`wandb`: off, offline or online: the run's scalars to Weights & Biases too (common.tracking)."""
        self.config, self.out = config, Path(out_dir)
        self.progress = progress
        if wandb not in ("off", "offline", "online"):
            raise ValueError(f"wandb {wandb!r}: choose off, offline or online")
        if wandb != "off" and importlib.util.find_spec("wandb") is None:
            raise ValueError("--wandb needs Weights & Biases: pip install 'fedv2g[wandb]'")
        self.wandb = wandb
        if config.strategy != "fedavg" or config.dp_clipping_norm > 0:
            raise ValueError(f"strategy {config.strategy!r} / dp-clipping-norm {config.dp_clipping_norm:g}: the local "
                             "engine averages with FedAvg (common.fedavg); robust rules and central DP are the "
                             "distributed run's (fedv2g launch, flwr run .)")
        check_device(config.device)
        if config.torch_threads:
            torch.set_num_threads(config.torch_threads)
        self.algorithm = algorithm(config.algo)
        self.loop = LoopConfig(**task.loop_settings(config))
        world = config.world_config()
        self.env = FleetEnv(world, InProcessGridLink(world.fleet.case), episode_batching=config.episode_batching)
        self.agent: BatchedAgent = make_agent(run_agent_config(config), list(self.env.ev_indices), config.seed,
                                              config.device)
        self.next_round = 0

    # ------------------------------------------------------------------ files
    def checkpoint_path(self, rnd: int) -> Path:
        return self.out / "checkpoints" / f"round-{rnd:03d}.pt"

    def save(self, rnd: int) -> Path:
        path = self.checkpoint_path(rnd)
        path.parent.mkdir(parents=True, exist_ok=True)
        # A continuous training simulation goes on from where the fleet stands: its state is part of the run's.
        carry = self.env.carry_state().to_arrays() if self.env.can_carry else None
        with replacing(path) as f:  # a killed run leaves no half checkpoint
            torch.save({"format": CHECKPOINT_FORMAT, "round": rnd, "run_spec": self.config.to_flower(),
                        "ev_indices": self.env.ev_indices.tolist(), "agent": self.agent.state_dict(),
                        "fleet_carry": carry}, f)
        return path

    def resume(self) -> int:
        """Load the last round's checkpoint; returns the next round to run (0 when there is none)."""
        done = [path for _, path in numbered_files(self.out / "checkpoints", "round-*.pt")]
        if not done:  # nothing to continue from: the run starts again, without a stopped start's rows
            self._truncate_metrics(0)
            return 0
        state = load_checkpoint(done[-1])
        conflicts = self.config.resume_conflicts(saved_run_config(state["run_spec"]))
        if conflicts:
            raise ValueError(f"--resume: {done[-1]} was written by another run ({'; '.join(conflicts)}); "
                             "use a new --out")
        self.agent.load_state_dict(state["agent"])
        if state.get("fleet_carry") is not None:
            self.env.restore_carry(Carry.from_arrays(state["fleet_carry"]))
        self.next_round = int(state["round"]) + 1
        self._truncate_metrics(self.next_round)
        return self.next_round

    def _truncate_metrics(self, first_round: int) -> None:
        path = self.out / "metrics.csv"
        if not path.exists():
            return
        with path.open() as f:
            rows = [r for r in csv.DictReader(f) if int(r["round"]) < first_round]
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, METRIC_FIELDS)
            writer.writeheader()
            writer.writerows(rows)

    # ------------------------------------------------------------------ the run
    def train(self, on_episode: Callable[[EpisodeMetrics], None] | None = None) -> list[EpisodeMetrics]:
        """Run the remaining rounds; `on_episode` is called after each episode (an outer progress bar)."""
        cfg, algo = self.config, self.algorithm
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.json").write_text(json.dumps(cfg.to_flower(), indent=2))
        path = self.out / "metrics.csv"
        new_file = not path.exists()
        writer_file = path.open("a", newline="")
        writer = csv.DictWriter(writer_file, METRIC_FIELDS)
        if new_file:
            writer.writeheader()
        board: list[Any] = [tensorboard(self.out / "tensorboard")]
        if self.wandb != "off":
            board.append(WandbRun(self.out, self.wandb, self.out.name, cfg.model_dump(mode="json")))
        total = (cfg.num_server_rounds - self.next_round) * cfg.episodes_per_round
        bar = _progress(total, f"{cfg.algo}", self.progress)
        history: list[EpisodeMetrics] = []
        if algo.federated and self.next_round == 0:
            # Algorithm 2, line 1: one global model to start from (targets too).
            first = first_global_model(run_agent_config(cfg), cfg.seed)
            self.agent.set_federated_arrays({k: np.repeat(v, self.agent.n_agents, axis=0) for k, v in first.items()},
                                            sync_targets=True)
        try:
            for rnd in range(self.next_round, cfg.num_server_rounds):
                for k in range(cfg.episodes_per_round):
                    episode = rnd * cfg.episodes_per_round + k
                    t0 = time.perf_counter()
                    m = run_episode(self.env, self.agent, cfg.seed, episode, grid_reward=algo.grid_reward,
                                    learn=True, loop=self.loop)
                    writer.writerow({"round": rnd, **m.row(), "seconds": round(time.perf_counter() - t0, 4)})
                    writer_file.flush()  # so that a user can follow a long run
                    add_scalars(board, "reward", {key: getattr(m, key) for key in ("sum", "power", "anxiety", "grid")},
                                episode)
                    history.append(m)
                    if on_episode is not None:
                        on_episode(m)
                    bar.update(1)
                    bar.set_postfix(round=rnd, sum=f"{m.sum:.1f}", grid=f"{m.grid:.1f}")
                if algo.federated:
                    # Algorithm 2, lines 7-11: average over the EVs, broadcast back to every EV.
                    keep = self.agent.head_keys() if algo.personal_heads else frozenset()
                    self.agent.set_federated_arrays(fedavg_agent_axis(self.agent.federated_arrays()),
                                                    sync_targets=cfg.sync_targets, keep=keep)
                self.save(rnd)
        finally:
            bar.close()
            writer_file.close()
            for tracker in board:
                if tracker is not None:
                    tracker.close()
        return history


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # noqa: BLE001 - any unreadable file gets the same clear message
        raise ValueError(f"checkpoint {path} is not a fedv2g checkpoint: {exc}") from None
    if isinstance(state, dict) and state.get("version") == 1 and "train_config" in state:  # format 1
        state = {**state, "format": CHECKPOINT_FORMAT,
                 "run_spec": saved_spec(from_train_config(state["train_config"])).to_flower()}
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT or "agent" not in state:
        raise ValueError(f"checkpoint {path} is not a fedv2g checkpoint (format {CHECKPOINT_FORMAT})")
    return state


def check_device(device: str) -> None:
    """ValueError for a CUDA device where torch sees none."""
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: torch sees no CUDA GPU on this machine")


def agent_from_checkpoint(path: str | Path, device: str = "cpu") -> tuple[BatchedAgent, RunSpec]:
    check_device(device)
    state = load_checkpoint(path)
    cfg = saved_spec({**state["run_spec"], "device": device})
    agent = make_agent(run_agent_config(cfg), state["ev_indices"], cfg.seed, device)
    agent.load_state_dict(state["agent"])
    return agent, cfg


def _progress(total: int, desc: str, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="ep", disable=not enabled, dynamic_ncols=True)
