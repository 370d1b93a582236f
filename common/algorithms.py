"""The algorithms by name: the five of §IV.D-E and FedSAC with personalised heads; what each learns from
and whether it federates.

The one list of algorithm names and what each means. The run spec validates against it, the ServerApp
reads `federated` from it without loading any learning code, and common.task gives each name its
agent (`agent`: the config model client.agents parses).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Algorithm:
    agent: Literal["sac", "ddpg", "td3"]  # the learning agent (client.agents)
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
}
ALGOS: tuple[str, ...] = tuple(ALGORITHMS)
PAPER_ALGOS: tuple[str, ...] = ("sac", "sac-marl", "ddpg-marl", "td3-marl", "fedsac")  # Table I's, a study's default


def algorithm(name: str) -> Algorithm:
    """The algorithm of a name; ValueError naming the choices for any other."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {', '.join(ALGOS)}")
    return ALGORITHMS[name]
