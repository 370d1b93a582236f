"""Batched-weight MLPs: every parameter has a leading agent axis, so N agents' networks run as one.

A layer's weight has shape (N, in, out) and its bias (N, 1, out); the input has shape (N, B, in) and
the output is ``torch.baddbmm(bias, x, weight)`` of shape (N, B, out). Agent i only ever touches row i,
so N agents batched together compute exactly what N single agents (N = 1) compute one by one.

Why baddbmm and not ``torch.func.stack_module_state`` + ``vmap``: with 2 shared CPU cores, 30 agents,
batch 512 and the paper's networks, the two measured the same within noise -- actor
forward+backward 31-36 ms with baddbmm vs 33-39 ms with vmap over ``functional_call``, critic 20-30 ms vs
26-27 ms -- because vmap lowers ``nn.Linear`` to the same bmm kernels. baddbmm wins on everything else:
the bias add is fused into the product (vmap adds a separate elementwise pass), the parameters are plain
named tensors an optimiser and FedAvg can use directly, and there is no functionalisation layer.

Initialisation is per agent: agent i's weights are drawn from its own ``torch.Generator`` (seeded from
the agent's seed), layer by layer, from U(-1/sqrt(in), 1/sqrt(in)) for weights and biases -- the
distribution of ``torch.nn.Linear``'s default init -- so agent i's initial weights do not depend on how
many agents are batched with it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


def _uniform(shape: tuple[int, ...], bound: float, generator: torch.Generator) -> torch.Tensor:
    return (torch.rand(shape, generator=generator, dtype=torch.float32) * 2.0 - 1.0) * bound


class BatchedLinear(nn.Module):
    """N independent affine maps ``y_i = x_i @ W_i + b_i``, one per agent, as one batched product."""

    def __init__(self, in_features: int, out_features: int, generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        self.in_features = in_features
        self.out_features = out_features
        bound = 1.0 / math.sqrt(in_features)
        # Draw weight then bias from each agent's own generator: agent i's values are independent of N.
        weights, biases = [], []
        for g in generators:
            weights.append(_uniform((in_features, out_features), bound, g))
            biases.append(_uniform((1, out_features), bound, g))
        self.weight = nn.Parameter(torch.stack(weights))
        self.bias = nn.Parameter(torch.stack(biases))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class BatchedMLP(nn.Module):
    """ReLU MLP trunk with an agent axis: (N, B, in) -> (N, B, hidden[-1])."""

    def __init__(self, in_features: int, hidden: Sequence[int], generators: Sequence[torch.Generator],
                 layer_norm: bool = False) -> None:
        super().__init__()
        sizes = [in_features, *hidden]
        self.layers = nn.ModuleList(BatchedLinear(a, b, generators) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        # LayerNorm without affine parameters before each ReLU (a regularised critic, as in Ball et al. 2023's
        # RLPD and CrossQ): the federated arrays stay the same set of weights and biases.
        self.layer_norm = layer_norm

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers:
            x = layer(x)
            if self.layer_norm:
                x = torch.nn.functional.layer_norm(x, (x.shape[-1],))
            # In place: baddbmm's backward does not need its output, and skipping one (N, B, 128)
            # allocation per layer measurably helps on CPU where these ops are memory-bound.
            x = torch.relu_(x)
        return x


class Critic(nn.Module):
    """Q(s, a): hidden ReLU layers on the concatenation [s, a] and a linear output (§IV.A)."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: Sequence[int], generators: Sequence[torch.Generator],
        layer_norm: bool = False,
    ) -> None:
        super().__init__()
        self.trunk = BatchedMLP(obs_dim + act_dim, hidden, generators, layer_norm)
        self.q = BatchedLinear(hidden[-1], 1, generators)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """obs (N, B, obs_dim), act (N, B, act_dim) -> Q (N, B)."""
        return self.q(self.trunk(torch.cat([obs, act], dim=-1))).squeeze(-1)


class GaussianActor(nn.Module):
    """SAC actor: hidden ReLU layers and two parallel linear heads, mu and log sigma (§IV.A, Eq. (21))."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int],
        generators: Sequence[torch.Generator],
        log_std_min: float,
        log_std_max: float,
    ) -> None:
        super().__init__()
        self.trunk = BatchedMLP(obs_dim, hidden, generators)
        self.mu = BatchedLinear(hidden[-1], act_dim, generators)
        self.log_std = BatchedLinear(hidden[-1], act_dim, generators)
        self.log_std_min = log_std_min
        self.log_std_max = log_std_max

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """obs (N, B, obs_dim) -> (mu, log_std), each (N, B, act_dim), log_std clamped for stability."""
        h = self.trunk(obs)
        # The two parallel heads as one product (weights side by side): one pass over h instead of
        # two, forward and backward; the result is the same as applying each head alone.
        w = torch.cat([self.mu.weight, self.log_std.weight], dim=-1)
        b = torch.cat([self.mu.bias, self.log_std.bias], dim=-1)
        mu, log_std = torch.baddbmm(b, h, w).split(self.mu.out_features, dim=-1)
        return mu, log_std.clamp(self.log_std_min, self.log_std_max)


class DeterministicActor(nn.Module):
    """DDPG/TD3 actor: hidden ReLU layers and one linear head, tanh-squashed by the caller."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: Sequence[int], generators: Sequence[torch.Generator]
    ) -> None:
        super().__init__()
        self.trunk = BatchedMLP(obs_dim, hidden, generators)
        self.mu = BatchedLinear(hidden[-1], act_dim, generators)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs (N, B, obs_dim) -> pre-squash action (N, B, act_dim)."""
        return self.mu(self.trunk(obs))


class CategoricalActor(nn.Module):
    """SAC-Discrete actor: hidden ReLU layers and one linear head of K logits, one per charging level."""

    def __init__(self, obs_dim: int, n_levels: int, hidden: Sequence[int],
                 generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        self.trunk = BatchedMLP(obs_dim, hidden, generators)
        self.logits = BatchedLinear(hidden[-1], n_levels, generators)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs (N, B, obs_dim) -> logits (N, B, K)."""
        return self.logits(self.trunk(obs))


class LevelCritic(nn.Module):
    """SAC-Discrete critic: Q(s, .) of every level at once, hidden ReLU layers on s and K linear outputs."""

    def __init__(self, obs_dim: int, n_levels: int, hidden: Sequence[int], generators: Sequence[torch.Generator],
                 layer_norm: bool = False) -> None:
        super().__init__()
        self.trunk = BatchedMLP(obs_dim, hidden, generators, layer_norm)
        self.q = BatchedLinear(hidden[-1], n_levels, generators)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs (N, B, obs_dim) -> Q (N, B, K)."""
        return self.q(self.trunk(obs))
