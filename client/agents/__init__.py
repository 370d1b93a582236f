"""Learning agents with a leading agent axis: SAC (the paper's), DDPG and TD3 (its baselines), and SAC-Discrete
over charging levels that hold exactly 0 (beyond the paper).

``make_agent(config, agent_ids, seed, device)`` builds the agent for ``config.algo``; an EV client
passes its one EV index (``agent_ids=[i]``), the local fleet engine ``agent_ids=30`` (= range(30)).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from client.agents.base import Agent, BatchedAgent, CheckpointMismatchError, agent_seed
from client.agents.config import (
    AgentConfig,
    AnyAgentConfig,
    DDPGConfig,
    DiscreteSACConfig,
    SACConfig,
    TD3Config,
    parse_agent_config,
)
from client.agents.discrete_sac import DiscreteSACAgent
from client.agents.replay import Batch, ReplayBuffer
from client.agents.sac import SACAgent
from client.agents.td3 import DDPGAgent, TD3Agent

__all__ = [
    "Agent",
    "AgentConfig",
    "Batch",
    "BatchedAgent",
    "CheckpointMismatchError",
    "DDPGAgent",
    "DDPGConfig",
    "DiscreteSACAgent",
    "DiscreteSACConfig",
    "ReplayBuffer",
    "SACAgent",
    "SACConfig",
    "TD3Agent",
    "TD3Config",
    "agent_seed",
    "make_agent",
    "parse_agent_config",
]


def make_agent(
    config: AnyAgentConfig,
    agent_ids: Sequence[int] | int,
    seed: int,
    device: torch.device | str = "cpu",
    chunk_size: int | None = None,
) -> BatchedAgent:
    """The batched agent for ``config.algo`` ('sac', 'sac-discrete', 'ddpg' or 'td3').

    ``chunk_size``: agents per update chunk (execution only, same result); None picks per device.
    """
    if isinstance(config, SACConfig):
        return SACAgent(config, agent_ids, seed, device, chunk_size)
    if isinstance(config, DiscreteSACConfig):
        return DiscreteSACAgent(config, agent_ids, seed, device, chunk_size)
    if isinstance(config, DDPGConfig):
        return DDPGAgent(config, agent_ids, seed, device, chunk_size)
    if isinstance(config, TD3Config):
        return TD3Agent(config, agent_ids, seed, device, chunk_size)
    raise TypeError("config: expected SACConfig, DiscreteSACConfig, DDPGConfig or TD3Config, "
                    f"got {type(config).__name__}")
