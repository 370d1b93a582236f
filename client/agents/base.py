"""What every learning agent offers, and the machinery SAC, DDPG and TD3 share.

An agent object holds N agents along a leading axis (``n_agents``); an EV client is N = 1. Agent i is
identified by ``agent_ids[i]`` (its EV index in the fleet) and all its random streams -- weight init,
exploration noise, update noise, replay sampling -- are seeded from (run seed, agent id, stream) alone,
so agent i's results do not depend on which or how many agents share the object. That is what makes a
30-agent process and 30 one-agent Flower clients compute the same thing.

Random noise is drawn on the CPU from per-agent ``torch.Generator``s and moved to the device, so the
streams are the same on CPU and CUDA.

Chunked updates: because agents never interact, an update may run the agents in chunks of
``chunk_size`` along the agent axis and give the same result. On CPU, chunks of ~6 agents keep each
(chunk, 512, 128) activation (1.6 MB) near the 2 MB/core L2 and measured ~15-25 % faster than all 30 at
once (8 MB activations), although it issues more ops; on a GPU one chunk of all agents is best. Each
chunk works on views of the batched parameters (``chunk_params``, ``call``) and writes its gradients into
the matching rows of ``param.grad`` (``store_grads``); then one fused Adam step updates all agents.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import nn

from client.agents.config import AnyAgentConfig
from client.agents.replay import Batch, ReplayBuffer
from common.ev_world.deadline import read_need

CHECKPOINT_FORMAT = 1

# Stream numbers of agent_seed(): one independent RNG stream per purpose.
STREAM_INIT, STREAM_ACT, STREAM_UPDATE, STREAM_REPLAY, STREAM_TEST, STREAM_PHASE = 0, 1, 2, 3, 4, 5
# Agents per update chunk on CPU (see module docstring); measured best 6-8 with 2 CPU cores (2 MB L2 each) on
# the 30-agent, batch-512 update that bench/train.py times.
CPU_CHUNK_SIZE = 6

ChunkParams = dict[str, dict[str, torch.Tensor]]


class CheckpointMismatchError(ValueError):
    """A checkpoint does not fit this agent (other algorithm, agent count or network shape)."""


@runtime_checkable
class Agent(Protocol):
    """The interface the local engine and the Flower client program against."""

    n_agents: int
    replay: ReplayBuffer

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """obs (N, obs_dim) -> actions (N, act_dim) float32 within [action_low, action_high]."""
        ...

    def update(self, batch: Batch) -> dict[str, np.ndarray]:
        """One gradient step for every agent; returns per-agent metrics, each an array of shape (N,)."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None: ...

    def federated_arrays(self) -> dict[str, np.ndarray]: ...

    def set_federated_arrays(self, arrays: Mapping[str, np.ndarray], sync_targets: bool = False) -> None: ...


HEAD_MODULES = ("mu", "log_std", "logits", "q")  # the output layers of the actors and critics (client.agents.networks)


def agent_seed(seed: int, agent_id: int, stream: int) -> int:
    """A 63-bit seed for one (run seed, agent id, stream), independent across all three."""
    if seed < 0 or agent_id < 0:
        raise ValueError(f"seed and agent_id must be >= 0, got seed={seed}, agent_id={agent_id}")
    state = np.random.SeedSequence(entropy=seed, spawn_key=(agent_id, stream)).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))


def torch_generators(seed: int, agent_ids: Sequence[int], stream: int) -> list[torch.Generator]:
    return [torch.Generator().manual_seed(agent_seed(seed, i, stream)) for i in agent_ids]


def squash_to_bounds(y: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """Affine map of y in [-1, 1] onto [low, high]: a = c + s*y, c = (high+low)/2, s = (high-low)/2.

    The clamp only guards float32 rounding at |y| = 1 (0.4 - 0.6 rounds below -0.2).
    """
    c, s = (high + low) / 2.0, (high - low) / 2.0
    return (c + s * y).clamp(low, high)


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Moving-average target update of §III.A (after Eq. (19)): theta_hat <- tau*theta + (1-tau)*theta_hat."""
    for t, s in zip(target.parameters(), source.parameters(), strict=True):
        t.lerp_(s, tau)


def per_agent_noise(
    generators: Sequence[torch.Generator], shape: tuple[int, ...], device: torch.device
) -> torch.Tensor:
    """Standard normal noise of shape (N, *shape): row i from agent i's own generator."""
    return torch.stack([torch.randn(shape, generator=g) for g in generators]).to(device)


def _shape(x: Any) -> tuple[int, ...]:
    return tuple(int(d) for d in x.shape)


class BatchedAgent:
    """State, checkpointing and federation shared by the batched SAC, DDPG and TD3 agents.

    Subclasses build ``self.nets`` (a ModuleDict of batched networks), ``self.optimizers`` and set
    ``FEDERATED`` (the network names FedAvg averages) and ``TARGETS`` (online -> target pairs).
    """

    FEDERATED: tuple[str, ...] = ()
    TARGETS: tuple[tuple[str, str], ...] = ()
    CRITICS: tuple[str, ...] = ()

    def __init__(
        self,
        config: AnyAgentConfig,
        agent_ids: Sequence[int] | int,
        seed: int,
        device: torch.device | str = "cpu",
        chunk_size: int | None = None,
    ) -> None:
        ids = list(range(agent_ids)) if isinstance(agent_ids, int) else [int(i) for i in agent_ids]
        if not ids:
            raise ValueError("agent_ids: need at least one agent")
        if len(set(ids)) != len(ids):
            raise ValueError(f"agent_ids: must be distinct, got {ids}")
        self.config = config
        self.agent_ids = ids
        self.n_agents = len(ids)
        self.seed = int(seed)
        self.device = torch.device(device)
        if chunk_size is None:
            chunk_size = CPU_CHUNK_SIZE if self.device.type == "cpu" else len(ids)
        if chunk_size < 1:
            raise ValueError(f"chunk_size: must be >= 1, got {chunk_size}")
        self.chunk_size = chunk_size
        self.n_updates = 0
        self.init_generators = torch_generators(self.seed, ids, STREAM_INIT)
        self.act_generators = torch_generators(self.seed, ids, STREAM_ACT)
        self.update_generators = torch_generators(self.seed, ids, STREAM_UPDATE)
        self.replay = ReplayBuffer(
            self.n_agents,
            config.obs_dim,
            config.act_dim,
            config.buffer_size,
            [agent_seed(self.seed, i, STREAM_REPLAY) for i in ids],
        )
        self.nets = nn.ModuleDict()
        self.optimizers: dict[str, torch.optim.Optimizer] = {}
        self._compiled: dict[str, Any] | None = None

    # ---------------------------------------------------------------- acting
    def _obs_tensor(self, obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        want = (self.n_agents, self.config.obs_dim)
        if _shape(obs) != want:
            raise ValueError(f"obs: shape {_shape(obs)}, expected {want} (n_agents, obs_dim)")
        return torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(1)

    def seed_test_actions(self, seed: int) -> None:
        """Draw the sampled test actions that follow from (`seed`, agent id) alone: a sampled policy's test
        is reproducible whatever the training drew before it (the training's own streams are replaced)."""
        self.act_generators = torch_generators(seed, self.agent_ids, STREAM_TEST)

    def from_uniform(self, actions: np.ndarray) -> np.ndarray:
        """The agent's action for a warm-up draw uniform over [action_low, action_high]: the draw itself for
        a continuous policy (a discrete one maps it onto its levels)."""
        return actions

    def sample_batch(self) -> Batch:
        """A mini-batch of ``config.batch_size`` per agent from this agent's replay buffer."""
        return self.replay.sample(self.config.batch_size, self.device)

    # ---------------------------------------------------------------- chunked updates
    def chunks(self) -> list[slice]:
        """Slices of the agent axis, ``chunk_size`` agents each."""
        return [slice(i, min(i + self.chunk_size, self.n_agents)) for i in range(0, self.n_agents, self.chunk_size)]

    def _whole(self, sl: slice) -> bool:
        return sl.start == 0 and sl.stop == self.n_agents

    def chunk_params(self, sl: slice, nets: Sequence[str]) -> ChunkParams:
        """Views of rows ``sl`` of the named networks' parameters, {net: {param name: view}}; the
        parameters themselves when the chunk is every agent."""
        if self._whole(sl):
            return {net: dict(self.nets[net].named_parameters()) for net in nets}
        return {net: {k: p[sl] for k, p in self.nets[net].named_parameters()} for net in nets}

    def call(self, net: str, params: ChunkParams, *args: torch.Tensor) -> Any:
        """Run network ``net`` on a chunk with the chunk's parameter views."""
        if self._compiled is not None:
            return self._compiled[net](params[net], *args)
        return torch.func.functional_call(self.nets[net], params[net], args)

    def compile_networks(self) -> BatchedAgent:
        """Run every network of the update through ``torch.compile`` (Inductor) instead of eager kernels.

        Same arithmetic up to float rounding. Off by default: bench/train measures both side by side and
        eager is the faster on this CPU (the update is bmm-bound and Inductor's kernels do not beat them).
        """
        def compiled(module: nn.Module) -> Any:
            return torch.compile(lambda p, *a: torch.func.functional_call(module, p, a), dynamic=False)

        self._compiled = {name: compiled(module) for name, module in self.nets.items()}
        return self

    def store_grads(self, loss: torch.Tensor, params: ChunkParams, nets: Sequence[str], sl: slice) -> None:
        """d loss / d (chunk views of ``nets``) written into rows ``sl`` of each parameter's .grad."""
        views = [v for net in nets for v in params[net].values()]
        grads = torch.autograd.grad(loss, views)
        full = [p for net in nets for _, p in self.nets[net].named_parameters()]
        whole = self._whole(sl)
        for p, g in zip(full, grads, strict=True):
            if whole:  # one chunk of every agent: the gradient is the .grad, copied only if it is a view
                # (the fused Adam kernel reads .grad with the parameter's strides; the actor heads'
                # gradients are column slices of one product's)
                p.grad = g if g.stride() == p.stride() else g.contiguous()
                continue
            if p.grad is None:
                p.grad = torch.zeros_like(p)
            p.grad[sl].copy_(g)

    def _optimizer(self, params: Iterator[nn.Parameter], lr: float) -> torch.optim.Optimizer:
        # Adam is elementwise, so one Adam over batched weights equals N separate Adams. The fused
        # kernel (one pass per tensor) measured 1.8 ms for SAC's three optimisers at N=30 vs 9.3 ms
        # with foreach on this CPU.
        return torch.optim.Adam(list(params), lr=lr, fused=True)

    def _critic_optimizer(self, lr: float) -> torch.optim.Optimizer:
        """One Adam over every critic in CRITICS, in that order."""
        return self._optimizer(iter([p for name in self.CRITICS for p in self.nets[name].parameters()]), lr)

    # ---------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit for bit: weights, optimizers, RNG states, replay buffer."""
        return {
            "format": CHECKPOINT_FORMAT,
            "algo": self.config.algo,
            "config": self.config.model_dump(mode="json"),
            "agent_ids": list(self.agent_ids),
            "seed": self.seed,
            "n_updates": self.n_updates,
            "nets": {k: v.detach().cpu().clone() for k, v in self.nets.state_dict().items()},
            "optimizers": {k: opt.state_dict() for k, opt in self.optimizers.items()},
            "rng": {
                "act": [g.get_state() for g in self.act_generators],
                "update": [g.get_state() for g in self.update_generators],
            },
            "replay": self.replay.state_dict(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a ``state_dict``; a checkpoint that does not fit raises CheckpointMismatchError."""
        if state.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointMismatchError(
                f"checkpoint format: got {state.get('format')!r}, this code reads {CHECKPOINT_FORMAT}"
            )
        if state["algo"] != self.config.algo:
            raise CheckpointMismatchError(f"checkpoint algo: got {state['algo']!r}, this agent is {self.config.algo!r}")
        if list(state["agent_ids"]) != self.agent_ids:
            raise CheckpointMismatchError(
                f"checkpoint agent_ids: got {list(state['agent_ids'])}, this agent has {self.agent_ids}"
            )
        self._check_tensors("checkpoint", state["nets"], self.nets.state_dict())
        self.nets.load_state_dict(state["nets"], strict=True)
        for name, opt in self.optimizers.items():
            opt.load_state_dict(state["optimizers"][name])
        for gens, key in ((self.act_generators, "act"), (self.update_generators, "update")):
            for g, s in zip(gens, state["rng"][key], strict=True):
                g.set_state(s)
        self.replay.load_state_dict(state["replay"])
        self.n_updates = int(state["n_updates"])

    @staticmethod
    def _check_tensors(what: str, given: Mapping[str, Any], expected: Mapping[str, torch.Tensor]) -> None:
        missing = sorted(set(expected) - set(given))
        unexpected = sorted(set(given) - set(expected))
        if missing or unexpected:
            raise CheckpointMismatchError(f"{what}: missing tensors {missing}, unexpected tensors {unexpected}")
        for name, ref in expected.items():
            if _shape(given[name]) != _shape(ref):
                raise CheckpointMismatchError(
                    f"{what} tensor '{name}' has shape {_shape(given[name])}, "
                    f"but this agent's is {_shape(ref)} (other network sizes or agent count?)"
                )

    # ---------------------------------------------------------------- federation
    def _federated_params(self) -> dict[str, torch.Tensor]:
        return {f"{net}.{name}": p for net in self.FEDERATED for name, p in self.nets[net].named_parameters()}

    def federated_arrays(self) -> dict[str, np.ndarray]:
        """The arrays FedAvg averages (Algorithm 2: actor phi and critics theta^k), each (N, ...), float32."""
        return {k: p.detach().cpu().numpy().copy() for k, p in self._federated_params().items()}

    def copy_online_to_targets(self) -> None:
        """Each target network becomes a copy of its online network; targets never take gradients."""
        for online, target in self.TARGETS:
            self.nets[target].load_state_dict(self.nets[online].state_dict())
            self.nets[target].requires_grad_(False)

    def request(self, actions: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """What the EV asks the pile for in state `obs`, given the policy's actions: 0 within the idle band
        (config.idle_band); a_max where the deadline guard finds that the EV cannot wait (config.deadline_guard)."""
        c = self.config
        band = c.idle_band
        out = np.where(np.abs(actions) < band, np.zeros_like(actions), actions) if band > 0 else actions
        if c.deadline_guard:
            must = read_need(obs, c.action_high, c.slot_hours, c.history_hours).must_charge
            out = np.where(must[:, None], np.asarray(c.action_high, dtype=out.dtype), out)
        return out

    def head_keys(self) -> frozenset[str]:
        """The federated arrays of the networks' output layers (actor mu / log sigma, critics' q): what a
        personalised federation (FedPer, Arivazhagan et al. 2019) keeps local."""
        return frozenset(k for k in self._federated_params() if k.split(".")[1] in HEAD_MODULES)

    @torch.no_grad()
    def set_federated_arrays(self, arrays: Mapping[str, np.ndarray], sync_targets: bool = False,
                             keep: frozenset[str] = frozenset()) -> None:
        """Overwrite the federated weights (Algorithm 2's broadcast), all but those named in ``keep`` (a
        personalised federation's heads). Temperature, optimizer state and replay stay local; target networks
        stay local too unless ``sync_targets`` copies the new online weights into them."""
        params = self._federated_params()
        self._check_tensors("federated arrays", arrays, params)
        for k, p in params.items():
            if k not in keep:
                p.copy_(torch.as_tensor(np.asarray(arrays[k]), dtype=p.dtype, device=p.device))
        if sync_targets:
            self.copy_online_to_targets()
