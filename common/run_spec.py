"""The run specification: every setting of a run, in one model, for every form of run.

The local engine (`fedv2g train`), the ClientApp, the ServerApp, the grid service (`fedv2g grid
serve --run-config`), the launcher (`fedv2g launch`) and compose all read one `RunSpec`; each
field's default is written here once, the paper's setting where it gives one (§IV, Table II), and the
components' configs that hold a run setting take its default from here. Its names are Flower's
run-config keys in kebab case (pyproject's `[tool.flwr.app.config]` holds them all:
tests/test_common_run_spec.py checks it against the `simulation` profile), and the command-line
options of `fedv2g train`, `fedv2g launch` and `fedv2g grid serve` are derived from the fields
(`add_spec_options`): `--num-evs` for `num_evs`, with the older spellings (`--evs`, `--rounds`,
`--episodes`) kept as aliases. `world` is a preset name, or the whole EV world as JSON text where
single readings differ from the preset's.

Profiles (`common.run_profiles.PROFILES`) are named sets of overrides of the defaults: `paper` (the
defaults), `quick` (a budget of minutes, and the learning settings measured for it), `quick-discrete`
(the README's main job: quick for the discrete head), `simulation` (the Simulation Engine's run,
pyproject's), `launch` (a small run on loopback), and the studies'. A field marked `identity` decides
what a run computes: a resumed run must keep it (`resume_conflicts`).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from common.algorithms import ALGOS, algorithm
from common.ev_world.config import EVWorldConfig, FleetConfig, PriceConfig, world_fields
from common.run_config_text import parse_run_config_text, run_config_text

GRID_PORT = 50151  # the grid service's port, wherever a run does not name another
# The run config a ServerApp or the local engine records in its out-dir, for a resumed run to be checked against.
RUN_CONFIG_FILE = "run-config.json"
# What a field of the world may not set: the run's own fields set it in every form of run.
WORLD_FROM_RUN = {("fleet", "num_evs"): "num-evs", ("fleet", "fleet_seed"): "fleet-seed",
                   ("prices", "source"): "price-source", ("prices", "dir"): "price-dir",
                   ("observe_grid",): "observe-grid"}


def run_key(name: str) -> str:
    """A RunSpec field's run-config key (kebab case: `num_evs` -> `num-evs`)."""
    return name.replace("_", "-")


Form = Literal["any", "distributed", "local"]


def setting(default: Any, description: str, *, identity: bool = False, aliases: tuple[str, ...] = (),
            form: Form = "any", **checks: Any) -> Any:
    """A RunSpec field: its default, what it does (the options' help), whether a resumed run must
    keep it (`identity`), older option spellings (`aliases`, e.g. "--evs"), and the form of run that
    reads it (`form`: any; only the distributed run's processes; only the local engine)."""
    return Field(default, description=description,
                 json_schema_extra={"identity": identity, "aliases": list(aliases), "form": form}, **checks)


def distributed_setting(default: Any, description: str, **kw: Any) -> Any:
    """A setting only the processes of a distributed run read (grid, server, client processes)."""
    return setting(default, description, form="distributed", **kw)


def local_setting(default: Any, description: str, **kw: Any) -> Any:
    """A setting only the local engine reads (its process and its final evaluation)."""
    return setting(default, description, form="local", **kw)


class RunSpec(BaseModel):
    """One run of the EV fleet, in any form; keys are kebab case in Flower's run config and pyproject."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True, alias_generator=run_key)

    # --- the run
    algo: str = setting("fedsac", f"algorithm: {', '.join(ALGOS)} (§IV.D-E)", identity=True)
    seed: int = setting(0, "run seed: agents' weights, episodes' days and drivers", identity=True, ge=0)
    num_server_rounds: int = setting(6, "federated rounds (§IV.B); a checkpoint after each", aliases=("--rounds",),
                                     ge=1, le=10_000)
    episodes_per_round: int = setting(5000, "episodes each EV runs per round (§IV.B)", identity=True,
                                      aliases=("--episodes",), ge=1, le=1_000_000)
    # --- the EVs' world
    world: EVWorldConfig = setting(EVWorldConfig(), "the EV world: a preset (paper, table-i, alternative; "
                                   "docs/modeling-choices.md), or JSON of common.ev_world.config.EVWorldConfig fields",
                                   identity=True)
    num_evs: int = setting(FleetConfig.model_fields["num_evs"].default, "EVs of the fleet (one SuperNode each)",
                           identity=True, aliases=("--evs",), ge=1, le=10_000)
    fleet_seed: int = setting(FleetConfig.model_fields["fleet_seed"].default,
                              "which stations each EV is given (common.ev_world.config.FleetConfig.fleet_seed)",
                              identity=True, ge=0)
    observe_grid: bool = setting(EVWorldConfig.model_fields["observe_grid"].default,
                                 "g_{t-1} and the EV's own g_i,{t-1} in the state, beyond the paper "
                                 "(common.ev_world.config.EVWorldConfig.observe_grid); not with episode-batching",
                                 identity=True)
    price_source: Literal["auto", "isone", "synthetic"] = setting(
        PriceConfig.model_fields["source"].default, "prices: the real ISO-NE files, the synthetic year, or auto",
        identity=True)
    price_dir: str = setting("", "folder of ISO-NE price files; empty: the default search")
    # --- learning (client.training, client.agents)
    gradient_steps: int = setting(24, "gradient steps after each episode (Algorithm 1, lines 19-28: one per slot)",
                                  identity=True,
                                  ge=0, le=10_000)
    learning_starts: int = setting(512, "transitions per EV of uniform random actions before learning starts",
                                   identity=True, ge=1, le=1_000_000)
    warmup_policy: Literal["uniform", "least-laxity"] = setting(
        "uniform", "the warm-up's actions: uniform random, or least laxity, a prior each EV computes from its own "
        "observation (beyond the paper)", identity=True)
    batch_size: int = setting(512, "mini-batch per EV and update (Table II)", identity=True, ge=1)
    init_alpha: float = setting(1.0, "SAC's initial temperature (algorithms on SAC only); the quick profile's 0.02: "
                                "docs/modeling-choices.md says why", identity=True, gt=0.0)
    gamma: float = setting(0.99, "agents' discount factor (Table II)", identity=True, ge=0.0, le=1.0)
    idle_band: float = setting(0.0, "EVs request 0 where the policy's action lies within this distance of 0 "
                               "(beyond the paper)", identity=True, ge=0.0, lt=0.2)
    deadline_guard: bool = setting(False, "EVs request a_max where they cannot wait and still reach SoC^d by t_x, "
                                   "whatever the policy chose (least laxity's test; beyond the paper)", identity=True)
    critic_layer_norm: bool = setting(False, "LayerNorm in the critics' hidden layers (beyond the paper)",
                                      identity=True)
    actor_lr: float = setting(1e-4, "actor's Adam learning rate delta_pi (paper: 1e-4)", identity=True, gt=0.0)
    critic_lr: float = setting(3e-4, "critics' Adam learning rate delta_Q (paper: 3e-4)", identity=True, gt=0.0)
    tau: float = setting(0.005, "soft target update rate tau (target <- tau online + (1 - tau) target)",
                         identity=True, gt=0.0, le=1.0)
    reward_scale: float = setting(1.0, "factor on the reward the EVs learn from; reported rewards keep eq. (17)'s "
                                  "scale (client.training.LoopConfig.reward_scale)", identity=True, gt=0.0, le=1.0)
    n_step: int = setting(1, "n-step transitions (client.training.LoopConfig.n_step)", identity=True, ge=1, le=24)
    day_end: Literal["auto", "truncate", "terminate"] = setting(
        "auto", "how the learner treats an episode's end at midnight (client.training.LoopConfig.day_end)",
        identity=True)
    sync_targets: bool = setting(False, "fedsac: also copy the averaged critics into the target critics",
                                 identity=True)
    # --- the discrete head's (algorithms *-discrete, client.agents.discrete_sac; beyond the paper)
    action_levels: str = setting("-0.2 0 0.5 1", "the charging rates a discrete head chooses from: increasing "
                                 "numbers within the action bounds, 0 among them", identity=True)
    target_entropy_scale: float = setting(0.3, "a discrete head's target entropy as a fraction of log K, the "
                                          "uniform policy's over its K levels", identity=True, gt=0.0, le=1.0)
    ev_phase: bool = setting(False, "a discrete head's EVs each see their own fixed random phase beside the state "
                             "(client.agents.config.DiscreteSACConfig.ev_phase)", identity=True)
    # --- the held-out test
    test_action: Literal["mean", "sample"] = setting(
        "mean", "the trained policy's test action: its mean (a Gaussian's squashed mean, a discrete head's most "
        "probable level) or a draw from it, seeded by the evaluation seed")
    # --- how EVs meet the grid's clock (the same rewards either way)
    episode_batching: bool = setting(False, "EVs choose an episode's actions first (g_t is not in the state; same "
                                     "rewards) and send them as episode-wire says")
    episode_wire: Literal["batch", "slots"] = distributed_setting(
        "batch", "with episode-batching: 'batch', one submission per episode that the grid solves as one batch; "
        "'slots', one submission per slot on the grid's per-slot barrier")
    # --- the server's aggregation (server.aggregation)
    strategy: Literal["fedavg", "fedmedian", "fedtrimmedavg", "krum", "bulyan"] = distributed_setting(
        "fedavg", "Flower's aggregation rule for the federated algorithms", identity=True)
    trim_beta: float = distributed_setting(0.2, "fedtrimmedavg: fraction of replies cut at each end", identity=True,
                                           ge=0.0, lt=0.5)
    byzantine_nodes: int = distributed_setting(0, "krum, bulyan: poisoned replies to withstand (f)", identity=True,
                                               ge=0)
    dp_clipping_norm: float = distributed_setting(
        0.0, "> 0 clips each EV's update to this L2 norm and adds Gaussian noise to the mean (Flower's central DP); "
        "0: off", identity=True, ge=0.0)
    dp_noise_multiplier: float = distributed_setting(0.0, "DP noise std = this x dp-clipping-norm / N", identity=True,
                                                     ge=0.0)
    # --- processes, deadlines and files of a distributed run
    grid_address: str = distributed_setting(f"127.0.0.1:{GRID_PORT}", "host:port of the grid service")
    grid_spawn: bool = distributed_setting(False, "the ServerApp starts the grid service itself (the Simulation "
                                           "Engine)")
    grid_secret_file: str = distributed_setting("", "the grid's secret (spawned grid only); empty: no credentials")
    slot_deadline_s: float = distributed_setting(5.0, "grid: seconds a slot waits for missing EVs",
                                                 aliases=("--deadline",), gt=0, le=3600)
    first_slot_deadline_s: float = distributed_setting(180.0, "grid: an episode's first slot's wait (EVs still "
                                                       "starting)", aliases=("--first-deadline",), gt=0)
    round_timeout_s: float = distributed_setting(3600.0, "server: how long a round waits for replies", gt=0)
    nodes_timeout_s: float = distributed_setting(600.0, "server: how long to wait for all SuperNodes", gt=0)
    max_empty_rounds: int = distributed_setting(2, "server: the run fails after this many rounds in a row with no "
                                                "usable reply (round 0: at once), naming the first ClientApp error",
                                                ge=1)
    out_dir: str = distributed_setting("runs/flower", "server: checkpoints and metrics")
    state_dir: str = distributed_setting("runs/flower/ev-state", "client: where each EV keeps its local state")
    resume: bool = setting(False, "continue from the last checkpoint in the run's folder")
    # --- the local engine's process and the held-out test
    eval_days: int = local_setting(100, "held-out weekdays of the final evaluation", ge=1, le=1000)
    device: str = local_setting("cpu", "torch device: cpu or cuda[:n]")
    torch_threads: int = local_setting(0, "torch CPU threads (0: torch's default)", ge=0, le=256)

    @field_validator("world", mode="before")
    @classmethod
    def _world_of(cls, value: Any) -> Any:
        # "paper" is the preset alone; JSON text (Flower's run config) or a mapping overrides single readings.
        if isinstance(value, str):
            return world_fields(value)
        return value

    @field_validator("world")
    @classmethod
    def _world_leaves_the_run_its_fields(cls, world: EVWorldConfig) -> EVWorldConfig:
        plain = EVWorldConfig(preset=world.preset)
        for path, key in WORLD_FROM_RUN.items():
            if field_at(world, path) != field_at(plain, path):
                raise ValueError(f"world sets {'.'.join(path)}: the run's {key} sets it")
        return world

    @field_validator("action_levels")
    @classmethod
    def _levels_are_numbers(cls, value: str) -> str:
        levels_of(value)
        return value

    @field_validator("algo")
    @classmethod
    def _known_algorithm(cls, value: str) -> str:
        algorithm(value)  # ValueError naming the choices
        return value

    @field_validator("device")
    @classmethod
    def _device(cls, value: str) -> str:
        if not (value == "cpu" or re.fullmatch(r"cuda(:\d+)?", value)):
            raise ValueError(f"device must be 'cpu' or 'cuda[:n]', got {value!r}")
        return value

    @model_validator(mode="after")
    def _wire_needs_batching(self) -> RunSpec:
        if self.episode_wire == "slots" and not self.episode_batching:
            raise ValueError("episode-wire 'slots' sends an episode chosen in advance: "
                             "it needs episode-batching = true")
        if self.observe_grid and self.episode_batching:
            raise ValueError("observe-grid puts g_{t-1} in the state, so each action waits for the grid's answer "
                             "to the slot before: it cannot run with episode-batching = true")
        return self

    @model_validator(mode="after")
    def _robust_rule_has_enough_evs(self) -> RunSpec:
        f = self.byzantine_nodes
        need = {"krum": 2 * f + 3, "bulyan": 4 * f + 3}.get(self.strategy, 0)  # Krum: n > 2f + 2; Bulyan: n >= 4f + 3
        if self.num_evs < need:
            raise ValueError(f"strategy {self.strategy} with byzantine-nodes = {f} needs at least {need} EVs, "
                             f"the run has {self.num_evs}")
        return self

    # --- what the run's pieces read
    def levels(self) -> tuple[float, ...]:
        """`action_levels` as numbers."""
        return levels_of(self.action_levels)

    def world_config(self) -> EVWorldConfig:
        """The EVs' world: `world` with the run's fleet, fleet seed, prices and grid signal."""
        world = self.world.with_run_prices(self.price_source, self.price_dir)
        fleet = world.fleet.model_copy(update={"num_evs": self.num_evs, "fleet_seed": self.fleet_seed})
        return world.model_copy(update={"fleet": fleet, "observe_grid": self.observe_grid})

    def resume_conflicts(self, saved: Mapping[str, Any]) -> list[str]:
        """What this run changes of the run it continues (`saved`: that run's whole run config,
        common.saved_run_config.saved_run_config): each identity field that differs. Everything else (more
        rounds, deadlines, addresses, folders, how an EV meets the clock, which gives the same rewards) may
        change."""
        now = self.to_flower()
        return [f"{k} = {saved[k]!r} in the run, {now[k]!r} now" for k in identity_keys() if saved[k] != now[k]]

    # --- the run in Flower's terms
    def to_flower(self) -> dict[str, Any]:
        """The run config as Flower holds it: kebab-case keys, TOML scalars (`world` as text)."""
        out = self.model_dump(by_alias=True, mode="json")
        out["world"] = world_text(self.world)
        return out

    def to_text(self) -> str:
        """The whole run config in `flwr run --run-config` syntax (how a launcher hands it to a process)."""
        return run_config_text(self.to_flower())

    @classmethod
    def from_text(cls, text: str) -> RunSpec:
        """The run of `flwr run --run-config` text: `key=value` pairs, TOML values; ValueError naming what is wrong."""
        return cls.from_flower(parse_run_config_text(text))

    @classmethod
    def from_flower(cls, run_config: Mapping[str, Any]) -> RunSpec:
        try:
            return cls.model_validate(dict(run_config))
        except ValidationError as exc:
            raise ValueError(f"run spec (pyproject [tool.flwr.app.config] / --run-config): {exc}") from None


def levels_of(text: str) -> tuple[float, ...]:
    """An `action-levels` text as numbers; ValueError naming what is wrong."""
    try:
        levels = tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError:
        raise ValueError(f"action-levels {text!r}: numbers separated by spaces, e.g. '-0.2 0 0.5 1'") from None
    if len(levels) < 2 or 0.0 not in levels or list(levels) != sorted(set(levels)):
        raise ValueError(f"action-levels {text!r}: at least two increasing numbers, 0 among them")
    return levels


def field_at(model: Any, path: tuple[str, ...]) -> Any:
    """The field of `model` a WORLD_FROM_RUN path names (("fleet", "num_evs"): `model.fleet.num_evs`)."""
    for name in path:
        model = getattr(model, name)
    return model


def world_text(world: EVWorldConfig) -> str:
    """`world` as one run-config value: its preset's name where it is the preset's world, else its JSON."""
    if world == EVWorldConfig(preset=world.preset):
        return world.preset
    return world.model_dump_json()


def identity_keys() -> tuple[str, ...]:
    """The run-config keys of the fields a resumed run must keep."""
    return tuple(run_key(name) for name, f in RunSpec.model_fields.items()
                 if (f.json_schema_extra or {}).get("identity"))  # type: ignore[union-attr]
