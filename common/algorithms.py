"""The five algorithms of §IV.D-E by name: what each learns from and whether it federates.

The one list of algorithm names. The run config validates against it, the ServerApp reads
`federated` from it without loading any learning code, and `client.training` pairs each name with
its agent's config model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Algorithm:
    agent: Literal["sac", "ddpg", "td3"]  # the learning agent (client.agents)
    grid_reward: bool  # learns from eq. (16)
    federated: bool  # FedAvg of actor and critics after every round (Algorithm 2)


ALGORITHMS: dict[str, Algorithm] = {
    "sac": Algorithm("sac", grid_reward=False, federated=False),  # the paper's ablation without (16)
    "sac-marl": Algorithm("sac", grid_reward=True, federated=False),
    "ddpg-marl": Algorithm("ddpg", grid_reward=True, federated=False),
    "td3-marl": Algorithm("td3", grid_reward=True, federated=False),
    "fedsac": Algorithm("sac", grid_reward=True, federated=True),
}
ALGOS: tuple[str, ...] = tuple(ALGORITHMS)


def algorithm(name: str) -> Algorithm:
    """The algorithm of a name; ValueError naming the choices for any other."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {', '.join(ALGOS)}")
    return ALGORITHMS[name]
