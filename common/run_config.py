"""The Flower run's settings: pyproject's `[tool.flwr.app.config]` (kebab-case), validated once.

Shared by the ServerApp and every ClientApp, so both read the same names with the same checks.
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from common.algorithms import algorithm

# The run config a ServerApp records in its out-dir, for a resumed run to be checked against.
RUN_CONFIG_FILE = "run-config.json"
# Run-config keys that a resumed run must keep (FlowerRunConfig.resume_conflicts).
RUN_IDENTITY = ("episodes-per-round", "algo", "seed", "gradient-steps", "learning-starts", "batch-size",
                "init-alpha", "reward-scale", "gamma", "idle-band", "critic-layer-norm", "n-step", "observe-grid",
                "num-evs", "fleet-seed", "price-source", "world", "strategy", "trim-beta", "byzantine-nodes",
                "dp-clipping-norm", "dp-noise-multiplier")


class FlowerRunConfig(BaseModel):
    """Run config of a distributed FedSAC run; keys are the kebab-case names in pyproject.toml."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True,
                              alias_generator=lambda name: name.replace("_", "-"))

    num_server_rounds: int = Field(3, ge=1, le=10_000, description="federated rounds")
    episodes_per_round: int = Field(4, ge=1, le=1_000_000, description="episodes each EV runs per round")
    # Checked against common.algorithms so that a bad name fails before any process of a run starts.
    algo: str = Field("fedsac", description="sac | sac-marl | ddpg-marl | td3-marl | fedsac (§IV.D-E)")
    seed: int = Field(0, ge=0, description="run seed (agents, price days, drivers): as the local engine's")
    gradient_steps: int = Field(12, ge=0, description="gradient steps after each episode")
    learning_starts: int = Field(128, ge=1, description="transitions per EV before learning starts")
    batch_size: int = Field(128, ge=1, description="mini-batch per EV and update")
    init_alpha: float = Field(0.02, gt=0.0, description="SAC's initial temperature (algorithms on SAC only; "
                              "paper: 1.0); 0.02 as the quick profile, docs/modeling-choices.md says why")
    reward_scale: float = Field(1.0, gt=0.0, le=1.0, description="factor on the reward the EVs learn from "
                                "(client.training.LoopConfig.reward_scale); reported rewards keep eq. (17)'s scale")
    world: Literal["table-i", "paper", "alternative"] = Field(
        "paper", description="EVs and grid: the world preset, the readings of the paper (common.ev_config)")
    gamma: float = Field(0.9, ge=0.0, le=1.0, description="agents' discount factor (paper: 0.99)")
    idle_band: float = Field(0.05, ge=0.0, lt=0.2, description="EVs request 0 where the policy's action lies within "
                             "this distance of 0 (client.agents config idle_band; beyond the paper)")
    critic_layer_norm: bool = Field(False, description="LayerNorm in the critics' hidden layers (beyond the paper)")
    n_step: int = Field(1, ge=1, le=24, description="n-step transitions (client.training.LoopConfig.n_step)")
    observe_grid: bool = Field(False, description="EVs: g_{t-1} and the EV's own g_i,{t-1} in the state, beyond the "
                               "paper (common.ev_config.EVWorldConfig.observe_grid); not with episode-batching")
    num_evs: int = Field(30, ge=1, le=10_000, description="EVs of the fleet (one SuperNode each)")
    fleet_seed: int = Field(0, ge=0, description="EVs and grid: which stations each EV is given "
                            "(common.ev_config.FleetConfig.fleet_seed)")
    strategy: Literal["fedavg", "fedmedian", "fedtrimmedavg", "krum", "bulyan"] = Field(
        "fedavg", description="server: Flower's aggregation rule for the federated algorithms (server.aggregation)")
    trim_beta: float = Field(0.2, ge=0.0, lt=0.5, description="fedtrimmedavg: fraction of replies cut at each end")
    byzantine_nodes: int = Field(0, ge=0, description="krum, bulyan: poisoned replies to withstand (f)")
    dp_clipping_norm: float = Field(0.0, ge=0.0, description="server: > 0 clips each EV's update to this L2 norm "
                                    "and adds Gaussian noise to the mean (Flower's central DP); 0: off")
    dp_noise_multiplier: float = Field(0.0, ge=0.0, description="server: DP noise std = this x dp-clipping-norm / N")
    grid_address: str = Field("127.0.0.1:50151", description="host:port of the grid service")
    grid_spawn: bool = Field(False, description="the ServerApp starts the grid service itself (simulation)")
    grid_secret_file: str = Field("", description="the grid's secret (spawned grid only); empty: no credentials")
    slot_deadline_s: float = Field(5.0, gt=0, description="grid: seconds a slot waits for missing EVs")
    first_slot_deadline_s: float = Field(180.0, gt=0, description="grid: first slot's wait (clients starting)")
    round_timeout_s: float = Field(3600.0, gt=0, description="server: how long a round waits for replies")
    nodes_timeout_s: float = Field(600.0, gt=0, description="server: how long to wait for all SuperNodes")
    max_empty_rounds: int = Field(2, ge=1, description="server: the run fails after this many rounds in a row with "
                                  "no usable reply (round 0: at once), naming the first ClientApp error")
    out_dir: str = Field("runs/flower", description="server: checkpoints and metrics")
    state_dir: str = Field("runs/flower/ev-state", description="client: where each EV keeps its local state")
    resume: bool = Field(False, description="server: continue from out-dir's last checkpoint")
    episode_batching: bool = Field(False, description="EVs choose an episode's actions first (g_t is not in the "
                                   "state; same rewards) and send them as episode-wire says")
    episode_wire: Literal["batch", "slots"] = Field(
        "batch", description="with episode-batching: 'batch', one submission per episode that the grid solves as "
        "one batch; 'slots', one submission per slot on the grid's per-slot barrier (the clock ticks per slot)")
    price_source: str = Field("auto", pattern="^(auto|isone|synthetic)$",
                              description="EVs and grid: real ISO-NE files, the synthetic year, or auto")
    price_dir: str = Field("", description="EVs and grid: folder of ISO-NE price files; empty: the default search")

    @field_validator("algo")
    @classmethod
    def _known_algorithm(cls, value: str) -> str:
        algorithm(value)  # ValueError naming the five
        return value

    @model_validator(mode="after")
    def _wire_needs_batching(self) -> FlowerRunConfig:
        if self.episode_wire == "slots" and not self.episode_batching:
            raise ValueError("episode-wire 'slots' sends an episode chosen in advance: "
                             "it needs episode-batching = true")
        return self

    @model_validator(mode="after")
    def _grid_signal_needs_slots(self) -> FlowerRunConfig:
        if self.observe_grid and self.episode_batching:
            raise ValueError("observe-grid puts g_{t-1} in the state, so each action waits for the grid's answer "
                             "to the slot before: it cannot run with episode-batching = true")
        return self

    @model_validator(mode="after")
    def _robust_rule_has_enough_evs(self) -> FlowerRunConfig:
        f = self.byzantine_nodes
        need = {"krum": 2 * f + 3, "bulyan": 4 * f + 3}.get(self.strategy, 0)  # Krum: n > 2f + 2; Bulyan: n >= 4f + 3
        if self.num_evs < need:
            raise ValueError(f"strategy {self.strategy} with byzantine-nodes = {f} needs at least {need} EVs, "
                             f"the run has {self.num_evs}")
        return self

    def price_overrides(self) -> dict[str, Any]:
        """PriceConfig fields that make every process of the run read the same prices.

        Flower runs a ClientApp from its own copy of the app, so a path found relative to the source
        tree would differ between processes; the launcher resolves the folder once and passes it.
        """
        out: dict[str, Any] = {"source": self.price_source}
        if self.price_dir:
            out["data_dir"] = self.price_dir
        return out

    def resume_conflicts(self, saved: Mapping[str, Any]) -> list[str]:
        """What a resumed run changes of the run it continues (`saved`: that run's to_flower()).

        The fields of RUN_IDENTITY decide what the rounds compute; a resumed run that changed one
        would mix two runs. Everything else (more rounds, deadlines, addresses, folders, how an
        EV meets the clock, which gives the same rewards) may change.
        """
        now = self.to_flower()
        return [f"{k} = {saved.get(k)!r} in the run, {now[k]!r} now" for k in RUN_IDENTITY if saved.get(k) != now[k]]

    def to_flower(self) -> dict[str, Any]:
        return self.model_dump(by_alias=True)

    def to_text(self) -> str:
        """The whole run config in `flwr run --run-config` syntax (how a launcher hands it to a process)."""
        return run_config_text(self.to_flower())

    @classmethod
    def from_text(cls, text: str) -> FlowerRunConfig:
        """The run config of `flwr run --run-config` text: `key=value` pairs, TOML values; ValueError
        naming what is wrong."""
        return cls.from_flower(parse_run_config_text(text))

    @classmethod
    def from_flower(cls, run_config: Mapping[str, Any]) -> FlowerRunConfig:
        try:
            return cls.model_validate(dict(run_config))
        except ValidationError as exc:
            raise ValueError(f"run config (pyproject [tool.flwr.app.config] / --run-config): {exc}") from None


def run_config_text(values: Mapping[str, Any]) -> str:
    """`key=value ...` in `flwr run --run-config` syntax: TOML values (strings quoted, booleans lower case)."""

    def toml(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            if '"' in v:
                raise ValueError(f"run config value {v!r}: a double quote cannot pass through --run-config")
            return f'"{v}"'
        return repr(v)

    return " ".join(f"{k}={toml(v)}" for k, v in values.items())


# A pair of `flwr run --run-config` text: Flower's own pattern (flwr.common.config.parse_config_args).
_PAIR = re.compile(r"(\S+?)=('[^']*'|\"[^\"]*\"|\S+)")


def parse_run_config_text(text: str) -> dict[str, Any]:
    """The pairs of `flwr run --run-config` text, read as Flower reads them (TOML values)."""
    pairs = _PAIR.findall(text)
    leftover = _PAIR.sub("", text).strip()
    if leftover:
        raise ValueError(f"run config text: {leftover[:80]!r} is not a key=value pair")
    try:
        return tomllib.loads("\n".join(f"{k} = {v}" for k, v in pairs))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"run config text: {exc}") from None


def numbered_files(folder: Path, pattern: str) -> list[tuple[int, Path]]:
    """(round, path) of the files in `folder` matching `pattern` whose name ends in -NNN, by round number
    (round-1000 after round-999); a name that does not end in a number is not a round's file."""
    found = ((p.stem.rsplit("-", 1)[-1], p) for p in Path(folder).glob(pattern))
    return sorted((int(r), p) for r, p in found if r.isdigit())


def check_resume(cfg: FlowerRunConfig, out_dir: Path) -> None:
    """ValueError naming each RUN_IDENTITY field in which `cfg` differs from the run recorded in `out_dir`."""
    path = Path(out_dir) / RUN_CONFIG_FILE
    if not path.exists():
        return
    conflicts = cfg.resume_conflicts(json.loads(path.read_text()))
    if conflicts:
        raise ValueError(f"resume of the run in {out_dir} with other settings: " + "; ".join(conflicts))
