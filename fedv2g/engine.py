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
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from client.agents import BatchedAgent, DDPGConfig, SACConfig, TD3Config, make_agent, parse_agent_config
from client.envs.fleet_env import FleetEnv
from client.envs.grid_link import InProcessGridLink
from client.training import EpisodeMetrics, LoopConfig, algo_spec, first_global_model, run_episode
from common.drivers import Carry
from common.ev_config import EVWorldConfig
from common.fedavg import fedavg_agent_axis
from common.run_config import numbered_files
from common.spaces import space_fields, world_spaces
from common.tracking import WandbRun, add_scalars, tensorboard

CHECKPOINT_VERSION = 1
METRIC_FIELDS = ("round", "episode", "date", "sum", "power", "anxiety", "grid", "learn", "g_mean_mw", "g_std_mw",
                 "v_min_pu", "seconds")


class TrainConfig(BaseModel):
    """One training run. Profiles fill the sizes; a --config file or flags override any field."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    algo: str = Field("fedsac", description="sac | sac-marl | ddpg-marl | td3-marl | fedsac (§IV.D-E)")
    seed: int = Field(0, ge=0, description="run seed: agents' weights, episodes' days and drivers")
    rounds: int = Field(3, ge=1, le=10_000, description="federated rounds (paper: 6); a checkpoint after each")
    episodes_per_round: int = Field(40, ge=1, le=1_000_000, description="episodes per round (paper: 5000)")
    loop: LoopConfig = Field(default_factory=LoopConfig, description="gradient steps and warm-up")
    agent: dict[str, Any] = Field(default_factory=dict, description="overrides of the agent's config fields")
    world: EVWorldConfig = Field(default_factory=EVWorldConfig, description="the EV world (prices, drivers, ...)")
    sync_targets: bool = Field(False, description="fedsac: also copy the averaged critics into the target critics")
    episode_batching: bool = Field(
        False, description="solve an episode's slots in one grid call (same rewards: g_t is not in the state)")
    eval_days: int = Field(100, ge=1, le=1000, description="held-out weekdays for the final evaluation")
    device: str = Field("cpu", description="torch device: cpu or cuda")
    torch_threads: int = Field(0, ge=0, le=256, description="torch CPU threads (0: torch's default)")

    @field_validator("world", mode="before")
    @classmethod
    def _world_preset(cls, v: Any) -> Any:
        # "world": "paper" is the preset alone; {"preset": ..., "battery": {...}} overrides single readings.
        return {"preset": v} if isinstance(v, str) else v

    @field_validator("algo")
    @classmethod
    def _known_algo(cls, v: str) -> str:
        algo_spec(v)
        return v

    @model_validator(mode="after")
    def _agent_matches_algo(self) -> TrainConfig:
        # The agent's own `algo` field follows from `algo`; a different one would train another
        # agent under this algorithm's name.
        wanted = algo_spec(self.algo).agent.model_fields["algo"].default
        if "algo" in self.agent and self.agent["algo"] != wanted:
            raise ValueError(f"agent.algo {self.agent['algo']!r} contradicts algo {self.algo!r} (its agent is "
                             f"{wanted!r}); set the top-level algo instead")
        return self

    @field_validator("device")
    @classmethod
    def _device(cls, v: str) -> str:
        if v.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError(f"device {v!r}: torch sees no CUDA GPU on this machine")
        if not (v == "cpu" or v.startswith("cuda")):
            raise ValueError(f"device must be 'cpu' or 'cuda[:n]', got {v!r}")
        return v

    def agent_config(self) -> Any:
        """The algorithm's agent config from `agent`, with its dimensions and action bounds from the world's
        spaces. A field of another algorithm's agent (SAC's temperature for DDPG and TD3) is left out, so
        that one profile serves all five; a field of none is an error."""
        model = algo_spec(self.algo).agent
        others = {f for m in (SACConfig, DDPGConfig, TD3Config) for f in m.model_fields} - set(model.model_fields)
        fields = {k: v for k, v in self.agent.items() if k not in others}
        shapes = space_fields(*world_spaces(self.world))  # the environment's spaces fix these
        return parse_agent_config({"algo": model.model_fields["algo"].default, **fields, **shapes})


PROFILES: dict[str, dict[str, Any]] = {
    # About 3 minutes on 2 CPU cores, evaluation included; every departure from the paper's settings
    # is measured in docs/modeling-choices.md ("Learning on the quick budget"). Batch 128 (paper 512)
    # with 12 gradient steps per episode gives three times the updates of 6 x 512 in the same CPU time,
    # enough to carry the fleet through the collapse that follows its warm-up; the warm-up is 128
    # transitions (6 episodes) of random actions. The ~1,400 updates leave the temperature where it
    # starts (alpha's Adam moves log alpha ~2e-4 per step), so it starts at 0.02 instead of SAC's 1:
    # with alpha 1 the policy stays near-uniform and its mean charges on arrival. Beyond the paper: an
    # idle band of 0.05 on the policy (a squashed Gaussian is never exactly idle, and eq. (16) charges any
    # other request the full penalty of its sign) and gamma 0.9 (the critic's values reach their fixed
    # point within the budget; with 0.99 its midnight values are a third of the returns it is fitting).
    "quick": {"rounds": 3, "episodes_per_round": 40,
              "agent": {"init_alpha": 0.02, "batch_size": 128, "idle_band": 0.05, "gamma": 0.9},
              "loop": {"gradient_steps_per_episode": 12, "learning_starts": 128}},
    # The paper's budget: 6 rounds x 5000 episodes (§IV.B), one gradient step per slot.
    "paper": {"rounds": 6, "episodes_per_round": 5000, "loop": {"gradient_steps_per_episode": 24,
                                                               "learning_starts": 512}},
}


def build_config(profile: str = "quick", overrides: dict[str, Any] | None = None) -> TrainConfig:
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")
    data = json.loads(json.dumps(PROFILES[profile]))
    for key, value in (overrides or {}).items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return TrainConfig.model_validate(data)


class LocalEngine:
    """The fleet, its batched agent and the run's files under `out_dir`."""

    def __init__(self, config: TrainConfig, out_dir: Path, *, progress: bool = True, wandb: str = "off"):
        """`wandb`: off, offline or online: the run's scalars to Weights & Biases too (common.tracking)."""
        self.config, self.out = config, Path(out_dir)
        self.progress = progress
        if wandb not in ("off", "offline", "online"):
            raise ValueError(f"wandb {wandb!r}: choose off, offline or online")
        if wandb != "off" and importlib.util.find_spec("wandb") is None:
            raise ValueError("--wandb needs Weights & Biases: pip install 'fedv2g[wandb]'")
        self.wandb = wandb
        if config.torch_threads:
            torch.set_num_threads(config.torch_threads)
        self.spec = algo_spec(config.algo)
        self.env = FleetEnv(config.world, InProcessGridLink(config.world.fleet.case),
                            episode_batching=config.episode_batching)
        self.agent: BatchedAgent = make_agent(config.agent_config(), list(self.env.ev_indices), config.seed,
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
        torch.save({"version": CHECKPOINT_VERSION, "round": rnd, "train_config": self.config.model_dump(mode="json"),
                    "ev_indices": self.env.ev_indices.tolist(), "agent": self.agent.state_dict(),
                    "fleet_carry": carry}, path)
        return path

    def resume(self) -> int:
        """Load the last round's checkpoint; returns the next round to run (0 when there is none)."""
        done = [path for _, path in numbered_files(self.out / "checkpoints", "round-*.pt")]
        if not done:  # nothing to continue from: the run starts again, without a stopped start's rows
            self._truncate_metrics(0)
            return 0
        state = load_checkpoint(done[-1])
        saved = TrainConfig.model_validate(state["train_config"])
        if saved.model_dump(exclude={"rounds", "device", "torch_threads"}) != self.config.model_dump(
                exclude={"rounds", "device", "torch_threads"}):
            raise ValueError(f"--resume: {done[-1]} was written by another configuration; use a new --out")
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
        cfg, spec = self.config, self.spec
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.json").write_text(cfg.model_dump_json(indent=2))
        path = self.out / "metrics.csv"
        new_file = not path.exists()
        writer_file = path.open("a", newline="")
        writer = csv.DictWriter(writer_file, METRIC_FIELDS)
        if new_file:
            writer.writeheader()
        board: list[Any] = [tensorboard(self.out / "tensorboard")]
        if self.wandb != "off":
            board.append(WandbRun(self.out, self.wandb, self.out.name, cfg.model_dump(mode="json")))
        total = (cfg.rounds - self.next_round) * cfg.episodes_per_round
        bar = _progress(total, f"{cfg.algo}", self.progress)
        history: list[EpisodeMetrics] = []
        if spec.federated and self.next_round == 0:
            # Algorithm 2, line 1: one global model to start from (targets too).
            first = first_global_model(cfg.agent_config(), cfg.seed)
            self.agent.set_federated_arrays({k: np.repeat(v, self.agent.n_agents, axis=0) for k, v in first.items()},
                                            sync_targets=True)
        try:
            for rnd in range(self.next_round, cfg.rounds):
                for k in range(cfg.episodes_per_round):
                    episode = rnd * cfg.episodes_per_round + k
                    t0 = time.perf_counter()
                    m = run_episode(self.env, self.agent, cfg.seed, episode, grid_reward=spec.grid_reward,
                                    learn=True, loop=cfg.loop)
                    writer.writerow({"round": rnd, **m.row(), "seconds": round(time.perf_counter() - t0, 4)})
                    writer_file.flush()  # so that a user can follow a long run
                    add_scalars(board, "reward", {key: getattr(m, key) for key in ("sum", "power", "anxiety", "grid")},
                                episode)
                    history.append(m)
                    if on_episode is not None:
                        on_episode(m)
                    bar.update(1)
                    bar.set_postfix(round=rnd, sum=f"{m.sum:.1f}", grid=f"{m.grid:.1f}")
                if spec.federated:
                    # Algorithm 2, lines 7-11: average over the EVs, broadcast back to every EV.
                    keep = self.agent.head_keys() if spec.personal_heads else frozenset()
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
    if not isinstance(state, dict) or state.get("version") != CHECKPOINT_VERSION or "agent" not in state:
        raise ValueError(f"checkpoint {path} is not a fedv2g checkpoint (version {CHECKPOINT_VERSION})")
    return state


def agent_from_checkpoint(path: str | Path, device: str = "cpu") -> tuple[BatchedAgent, TrainConfig]:
    state = load_checkpoint(path)
    cfg = TrainConfig.model_validate({**state["train_config"], "device": device})
    agent = make_agent(cfg.agent_config(), state["ev_indices"], cfg.seed, device)
    agent.load_state_dict(state["agent"])
    return agent, cfg


def _progress(total: int, desc: str, enabled: bool) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="ep", disable=not enabled, dynamic_ncols=True)
