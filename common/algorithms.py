"""The algorithms by name: the five of §IV.D-E, FedSAC with personalised heads and the SAC algorithms with a
discrete head; what each learns from, whether it federates and which policy head it has.

The one list of algorithm names and what each means. The run spec validates against it, the ServerApp
reads `federated` from it without loading any learning code, and common.task gives each name its
agent (`agent`: the config model client.agents parses).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Algorithm:
    agent: Literal["sac", "sac-discrete", "ddpg", "td3"]  # the learning agent (client.agents)
    grid_reward: bool  # learns from eq. (16)
    federated: bool  # FedAvg of actor and critics after every round (Algorithm 2)
    personal_heads: bool = False  # FedPer: each EV keeps its networks' output layers, the rest is averaged


ALGORITHMS: dict[str, Algorithm] = {
    "sac": Algorithm("sac", grid_reward=False, federated=False),  # the paper's ablation without (16)
    "sac-marl": Algorithm("sac", grid_reward=True, federated=False),
    "ddpg-marl": Algorithm("ddpg", grid_reward=True, federated=False),
    "td3-marl": Algorithm("td3", grid_reward=True, federated=False),
    "fedsac": Algorithm("sac", grid_reward=True, federated=True),
    # Beyond the paper: FedAvg of every layer but the output layers, which stay each EV's own (FedPer), so
    # EVs in the same state may act differently, as the grid reward asks of EVs charging together.
    "fedsac-per": Algorithm("sac", grid_reward=True, federated=True, personal_heads=True),
    # Beyond the paper: the same three SAC algorithms with a discrete head (SAC-Discrete) over charging levels
    # that hold exactly 0, so that idling, eq. (16)'s free case, is a choice (client.agents.discrete_sac).
    "fedsac-discrete": Algorithm("sac-discrete", grid_reward=True, federated=True),
    "fedsac-discrete-per": Algorithm("sac-discrete", grid_reward=True, federated=True, personal_heads=True),
    "sac-marl-discrete": Algorithm("sac-discrete", grid_reward=True, federated=False),
    "sac-discrete": Algorithm("sac-discrete", grid_reward=False, federated=False),
}
ALGOS: tuple[str, ...] = tuple(ALGORITHMS)
PAPER_ALGOS: tuple[str, ...] = ("sac", "sac-marl", "ddpg-marl", "td3-marl", "fedsac")  # Table I's, a study's default


def head(name: str) -> Literal["gaussian", "discrete", "deterministic"]:
    """The policy head of an algorithm: SAC's squashed Gaussian (the paper's), SAC-Discrete's categorical
    over charging levels, or DDPG's and TD3's deterministic actor."""
    agent = algorithm(name).agent
    return "gaussian" if agent == "sac" else "discrete" if agent == "sac-discrete" else "deterministic"


def algorithm(name: str) -> Algorithm:
    """The algorithm of a name; ValueError naming the choices for any other."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {', '.join(ALGOS)}")
    return ALGORITHMS[name]
