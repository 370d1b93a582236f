"""Pydantic configs of the learning agents, one model per algorithm (defaults = the paper's §IV.A; those of the
run's settings are the run spec's, common.run_spec.RunSpec).

The shape fields (obs_dim, act_dim, action_low, action_high) default to the spaces of the default world
(common.ev_world.spaces); a run on another world passes its own (`space_fields`).

``AgentConfig`` is the discriminated union on ``algo``; ``parse_agent_config`` validates a plain mapping
(from a TOML/JSON file or a Flower message) into the right model. Validation errors name the field, the
value and the limit (pydantic's messages), and unknown fields are rejected.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PositiveInt, TypeAdapter, model_validator

from common import task
from common.ev_world.config import EVWorldConfig
from common.ev_world.spaces import space_fields, world_spaces
from common.run_spec import RunSpec, levels_of

PAPER_ACTOR_HIDDEN: tuple[int, ...] = (128, 128, 128, 128)
PAPER_CRITIC_HIDDEN: tuple[int, ...] = (128, 128, 128)
_DEFAULT_SHAPES = space_fields(*world_spaces(EVWorldConfig()))  # one EV of the default (paper) world
# The run settings an agent holds: their defaults are the run spec's (the paper's; common.task.agent_settings).
_RUN = RunSpec.model_fields


class _AgentConfigBase(BaseModel):
    """Fields shared by SAC, DDPG and TD3 (the paper uses the same settings for all three, §IV.E)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    obs_dim: int = Field(_DEFAULT_SHAPES["obs_dim"], gt=0,
                         description="State size: the observation space's (common.ev_world.spaces.ObservationLayout).")
    act_dim: int = Field(_DEFAULT_SHAPES["act_dim"], gt=0,
                         description="Action size: the EV's charging rate a_t (one number).")
    action_low: float = Field(_DEFAULT_SHAPES["action_low"],
                              description="Lowest charging rate (maximum V2G discharge), §IV.A.")
    action_high: float = Field(_DEFAULT_SHAPES["action_high"],
                               description="Highest charging rate (maximum G2V charge), §IV.A.")
    actor_hidden: tuple[PositiveInt, ...] = Field(
        PAPER_ACTOR_HIDDEN, min_length=1, description="Actor hidden layer widths (paper: 4 x 128, ReLU)."
    )
    critic_hidden: tuple[PositiveInt, ...] = Field(
        PAPER_CRITIC_HIDDEN, min_length=1, description="Critic hidden layer widths (paper: 3 x 128, ReLU)."
    )
    idle_band: float = Field(
        _RUN["idle_band"].default, ge=0.0, lt=0.2,
        description="The EV's controller requests no power (a = 0, eq. (16)'s idle case) when the policy's action "
        "lies within this distance of 0; beyond the paper. A squashed Gaussian never outputs 0 exactly, and any "
        "other request pays eq. (16)'s full charger's or discharger's penalty; replay keeps the policy's action.")
    deadline_guard: bool = Field(
        _RUN["deadline_guard"].default,
        description="The EV's controller requests a_max whatever the policy chose where it cannot wait this slot "
        "and still reach SoC^d by its anxiety onset (least laxity's test, common.ev_world.deadline): a shield an EV "
        "computes from its own observation, beyond the paper. The learner then chooses only where there is slack; "
        "replay keeps the policy's action, as for the idle band (the guard is part of the EV's response to it).")
    history_hours: int | None = Field(None, ge=1, description="The state's price history, where the guard reads "
                                      "it (None: the state's width less its 5 EV values).")
    slot_hours: float = Field(1.0, gt=0.0, description="The slot's length in hours, where the guard reads it.")
    critic_layer_norm: bool = Field(
        _RUN["critic_layer_norm"].default,
        description="LayerNorm (no affine parameters) before each hidden ReLU of the critics: a regularised "
        "critic (RLPD, CrossQ), beyond the paper; the federated weights are the same arrays either way.")
    gamma: float = Field(_RUN["gamma"].default, ge=0.0, le=1.0, description="Discount factor gamma (paper: 0.99).")
    tau: float = Field(
        _RUN["tau"].default,
        gt=0.0,
        le=1.0,
        description="Soft target update rate tau: target <- tau*online + (1-tau)*target.",
    )
    actor_lr: float = Field(_RUN["actor_lr"].default, gt=0.0,
                            description="Actor Adam learning rate delta_pi (paper: 1e-4).")
    critic_lr: float = Field(_RUN["critic_lr"].default, gt=0.0,
                             description="Critic Adam learning rate delta_Q (paper: 3e-4).")
    buffer_size: int = Field(10_000, gt=0, description="Replay buffer capacity per agent (paper: 10,000).")
    batch_size: int = Field(_RUN["batch_size"].default, gt=0,
                            description="Mini-batch size per agent and update (paper: 512).")

    @model_validator(mode="after")
    def _bounds_ordered(self) -> _AgentConfigBase:
        if not self.action_low < self.action_high:
            raise ValueError(f"action_low ({self.action_low}) must be less than action_high ({self.action_high})")
        return self


class SACConfig(_AgentConfigBase):
    """Soft Actor-Critic with twin critics and automatic temperature (§III.A, Algorithm 1)."""

    algo: Literal["sac"] = Field("sac", description="Algorithm tag.")
    alpha_lr: float = Field(2e-4, gt=0.0, description="Temperature Adam learning rate delta_alpha (2e-4).")
    init_alpha: float = Field(_RUN["init_alpha"].default, gt=0.0,
                              description="Initial temperature alpha (SB3/CleanRL default 1).")
    target_entropy: float | None = Field(
        None, description="Target entropy H of Eq. (23); None means -act_dim (the SAC paper's heuristic)."
    )
    log_std_min: float = Field(-20.0, description="Lower clamp of the actor's log sigma head.")
    log_std_max: float = Field(2.0, description="Upper clamp of the actor's log sigma head.")

    @model_validator(mode="after")
    def _log_std_ordered(self) -> SACConfig:
        if not self.log_std_min < self.log_std_max:
            raise ValueError(f"log_std_min ({self.log_std_min}) must be less than log_std_max ({self.log_std_max})")
        return self

    @property
    def resolved_target_entropy(self) -> float:
        return -float(self.act_dim) if self.target_entropy is None else self.target_entropy


class DDPGConfig(_AgentConfigBase):
    """DDPG baseline (§IV.E): deterministic actor, one critic, target copies of both."""

    algo: Literal["ddpg"] = Field("ddpg", description="Algorithm tag.")
    exploration_noise: float = Field(
        0.1, ge=0.0, description="Std of Gaussian action noise, as a fraction of the action half-range."
    )


class TD3Config(_AgentConfigBase):
    """TD3 baseline (§IV.E): clipped double-Q, target policy smoothing, delayed policy updates."""

    algo: Literal["td3"] = Field("td3", description="Algorithm tag.")
    exploration_noise: float = Field(
        0.1, ge=0.0, description="Std of Gaussian action noise, as a fraction of the action half-range."
    )
    policy_noise: float = Field(
        0.2, ge=0.0, description="Std of target policy smoothing noise, fraction of the action half-range."
    )
    noise_clip: float = Field(
        0.5, ge=0.0, description="Clip of the smoothing noise, fraction of the action half-range."
    )
    policy_delay: int = Field(2, ge=1, description="Critic updates per actor (and target) update.")




class DiscreteSACConfig(_AgentConfigBase):
    """SAC-Discrete (Christodoulou 2019) over a set of charging levels that holds exactly 0 (beyond the paper).

    The policy chooses one of ``levels`` each slot, so idling (a = 0, eq. (16)'s free case) is a choice the
    policy can make with certainty, where a squashed Gaussian never outputs 0 exactly."""

    algo: Literal["sac-discrete"] = Field("sac-discrete", description="Algorithm tag.")
    levels: tuple[float, ...] = Field(levels_of(_RUN["action_levels"].default), min_length=2,
                                      description="The charging rates the policy chooses from, increasing, 0 among "
                                      "them, within [action_low, action_high].")
    alpha_lr: float = Field(2e-4, gt=0.0, description="Temperature Adam learning rate delta_alpha (2e-4).")
    init_alpha: float = Field(_RUN["init_alpha"].default, gt=0.0, description="Initial temperature alpha.")
    target_entropy_scale: float = Field(
        _RUN["target_entropy_scale"].default, gt=0.0, le=1.0,
        description="Target entropy H of Eq. (23) as a fraction of the uniform policy's, log K (CleanRL's "
        "sac_atari: 0.89)")

    ev_phase: bool = Field(
        _RUN["ev_phase"].default,
        description="Each agent's own fixed random phase, a number in [0, 1) from (seed, agent id), as one more "
        "input of its actor and critics: one averaged policy can then put EVs in the same state into "
        "different slots (beyond the paper).")

    @property
    def net_obs_dim(self) -> int:
        """The networks' input: the state, and the phase where there is one."""
        return self.obs_dim + int(self.ev_phase)

    @model_validator(mode="after")
    def _levels_hold_idle(self) -> DiscreteSACConfig:
        lv = self.levels
        if any(b <= a for a, b in zip(lv[:-1], lv[1:], strict=False)):
            raise ValueError(f"levels {lv}: must be strictly increasing")
        if 0.0 not in lv:
            raise ValueError(f"levels {lv}: must hold 0 (idle)")
        if lv[0] < self.action_low or lv[-1] > self.action_high:
            raise ValueError(f"levels {lv}: must lie within [{self.action_low}, {self.action_high}]")
        if self.act_dim != 1:
            raise ValueError(f"levels: one charging rate per EV (act_dim 1), got act_dim {self.act_dim}")
        return self

    @property
    def resolved_target_entropy(self) -> float:
        return self.target_entropy_scale * math.log(len(self.levels))


AnyAgentConfig = SACConfig | DiscreteSACConfig | DDPGConfig | TD3Config
AgentConfig = Annotated[AnyAgentConfig, Field(discriminator="algo")]
_ADAPTER: TypeAdapter[AnyAgentConfig] = TypeAdapter(AgentConfig)


def parse_agent_config(data: Mapping[str, Any]) -> AnyAgentConfig:
    """Validate a mapping with an ``algo`` key ('sac', 'sac-discrete', 'ddpg', 'td3') into its config model."""
    return _ADAPTER.validate_python(dict(data))


def run_agent_config(run: RunSpec) -> AnyAgentConfig:
    """Every EV's agent config in run `run`: the run's assembly (common.task.agent_settings), the same in the
    local engine and in each EV's ClientApp."""
    return parse_agent_config(task.agent_settings(run))
