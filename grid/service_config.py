"""How the grid service runs its clock (`GridServiceConfig`): the feeder, the solver, the fleet, the
deadlines, the wire and where a restarted grid starts. The settings a run decides have the run spec's
defaults (common.run_spec.RunSpec), and common.task.grid_settings builds them from a run."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from common import task
from common.ev_world.battery import power_limits_mw
from common.ev_world.config import BatteryConfig, FleetConfig
from common.run_spec import RunSpec


def _battery_limits_mw(b: BatteryConfig) -> tuple[float, float]:
    return power_limits_mw(b.a_min, b.a_max, b.capacity_mwh, b.eta_c, b.eta_d)


# The run settings the grid shares: their defaults are the run spec's, and the fleet's are the EVs' world's.
_RUN = RunSpec.model_fields
_FLEET = FleetConfig.model_fields
_WIRE = task.grid_wire(RunSpec())  # the wire of a run at the run spec's defaults


class GridServiceConfig(BaseModel):
    """How the grid service runs the world; every field has a default for a local run."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    case: str = Field(_FLEET["case"].default, description="MATPOWER case of the feeder")
    solver: str = Field("sweep", pattern="^(sweep|ipopt)$", description="sweep (fast, exact) or ipopt (the OPF)")
    num_evs: int = Field(_RUN["num_evs"].default, ge=1, le=10_000,
                       description="EVs of each episode: an episode starts when all joined")
    slots_per_episode: int = Field(24, ge=1, le=24 * 31, description="hourly slots per episode (24: one day)")
    slot_deadline_s: float = Field(_RUN["slot_deadline_s"].default, gt=0, le=3600,
                                   description="how long a slot waits for missing EVs")
    first_slot_deadline_s: float = Field(
        _RUN["first_slot_deadline_s"].default, gt=0, le=3600,
        description="deadline of an episode's first slot, which also waits for all num_evs to join: "
        "clients may still be starting (importing torch)",
    )
    ev_power_min_mw: float = Field(
        default_factory=lambda: _battery_limits_mw(BatteryConfig())[0], le=0,
        description="least power an EV may submit (eq. (8), V2G bound): -a_v2g C eta_d; default: the default battery's",
    )
    ev_power_max_mw: float = Field(
        default_factory=lambda: _battery_limits_mw(BatteryConfig())[1], ge=0,
        description="most power an EV may submit (eq. (8), G2V bound): a_g2v C / eta_c; default: the default battery's",
    )
    wire: Literal["slots", "batch"] = Field(
        _WIRE,
        description="how an episode is submitted, the grid's setting, never the first submitter's: "
        "'slots', one slot at a time; 'batch', all its slots in one submission solved at once (a run's "
        "episode-batching and episode-wire decide it: common.task.grid_wire)")
    seed: int = Field(_RUN["seed"].default, ge=0, description="the run's seed: it seeds the choice of price days, "
                      "shared with the EVs")
    fleet_seed: int = Field(_RUN["fleet_seed"].default,
                            description="the EVs' FleetConfig.fleet_seed: which stations EV K is given at Join")
    run_episodes: int | None = Field(
        None, ge=1, description="episodes of the run (rounds x episodes per round): no EV may name one beyond; "
        "None: a grid of no particular run, any episode")
    episodes_per_round: int | None = Field(None, ge=1, description="the run's episodes per round: a resumed run "
                                           "starts at a multiple of this; None: a grid of no particular run, "
                                           "where any episode may start a round")
    resumed: bool = Field(False, description="False: the run starts at episode 0, so a fresh grid opens there and "
                          "nowhere else; True: at the first episode of any round (a resumed run's)")
    first_episode: int | None = Field(None, ge=0, description="a restarted grid opens this episode first (the first "
                                      "of the round its restart marker recorded) or the next round's first; None: as "
                                      "`resumed` says")
    episode_record: str | None = Field(None, description="a file where the grid records each episode it opens (its "
                                       "restart marker), so that a grid started again knows where the fleet was")
    distinct_home_buses: bool = Field(_FLEET["distinct_home_buses"].default,
                                      description="the EVs' FleetConfig.distinct_home_buses")

    @property
    def round_length(self) -> int:
        """Episodes per round (1 for a grid of no particular run: each episode may start one)."""
        return self.episodes_per_round or 1

    @model_validator(mode="after")
    def _limits(self) -> GridServiceConfig:
        if self.ev_power_min_mw >= self.ev_power_max_mw:
            raise ValueError(f"ev_power_min_mw {self.ev_power_min_mw} must be below ev_power_max_mw")
        return self
