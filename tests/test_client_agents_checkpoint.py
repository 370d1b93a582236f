"""Save/load: a round trip restores everything (weights, optimizers, RNGs, replay); misfits are named."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from client.agents import CheckpointMismatchError, DDPGConfig, DiscreteSACConfig, SACConfig, TD3Config, make_agent

pytestmark = pytest.mark.usefixtures("one_torch_thread")


CONFIGS = [SACConfig(batch_size=16, buffer_size=50), DiscreteSACConfig(batch_size=16, buffer_size=50),
           DDPGConfig(batch_size=16), TD3Config(batch_size=16)]


def step(agent, rng: np.random.Generator, n_steps: int = 12, n_updates: int = 3) -> np.ndarray:
    n = agent.n_agents
    acts = []
    for _ in range(n_steps):
        obs = rng.standard_normal((n, 53), dtype=np.float32)
        a = agent.act(obs)
        acts.append(a)
        agent.replay.add(obs, a, rng.standard_normal(n, dtype=np.float32), obs, np.zeros(n, np.float32))
    for _ in range(n_updates):
        agent.update(agent.sample_batch())
    return np.stack(acts)


def roundtrip(state: dict) -> dict:
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: c.algo)
def test_resumed_agent_continues_exactly_like_the_original(config) -> None:
    original = make_agent(config, 3, seed=9)
    step(original, np.random.default_rng(0))
    restored = make_agent(config, 3, seed=123)  # other seed: everything must come from the checkpoint
    restored.load_state_dict(roundtrip(original.state_dict()))
    assert restored.n_updates == original.n_updates and len(restored.replay) == len(original.replay)

    a1 = step(original, np.random.default_rng(1))
    a2 = step(restored, np.random.default_rng(1))
    np.testing.assert_array_equal(a1, a2)
    for (k, v1), v2 in zip(original.nets.state_dict().items(), restored.nets.state_dict().values(), strict=True):
        assert torch.equal(v1, v2), k


def test_replay_wraparound_survives_a_round_trip() -> None:
    cfg = SACConfig(batch_size=8, buffer_size=10)
    agent = make_agent(cfg, 2, seed=0)
    step(agent, np.random.default_rng(0), n_steps=23, n_updates=1)  # pointer wrapped twice
    other = make_agent(cfg, 2, seed=0)
    other.load_state_dict(roundtrip(agent.state_dict()))
    assert (other.replay.pos, other.replay.size) == (3, 10)
    np.testing.assert_array_equal(other.replay.obs, agent.replay.obs)


def test_other_network_shape_is_named_with_both_shapes() -> None:
    small = make_agent(SACConfig(actor_hidden=(64, 64, 64, 64)), 2, seed=0)
    paper = make_agent(SACConfig(), 2, seed=0)
    with pytest.raises(CheckpointMismatchError) as err:
        paper.load_state_dict(small.state_dict())
    msg = str(err.value)
    assert "'actor.trunk.layers.0.weight'" in msg and "(2, 53, 64)" in msg and "(2, 53, 128)" in msg


def test_other_layer_count_names_the_missing_tensors() -> None:
    three = make_agent(SACConfig(actor_hidden=(128, 128, 128)), 1, seed=0)
    paper = make_agent(SACConfig(), 1, seed=0)
    with pytest.raises(CheckpointMismatchError, match=r"missing tensors \['actor\.trunk\.layers\.3\.bias'"):
        paper.load_state_dict(three.state_dict())


def test_other_algorithm_or_agent_count_is_refused() -> None:
    sac = make_agent(SACConfig(), 2, seed=0)
    with pytest.raises(CheckpointMismatchError, match="algo: got 'td3', this agent is 'sac'"):
        sac.load_state_dict(make_agent(TD3Config(), 2, seed=0).state_dict())
    with pytest.raises(CheckpointMismatchError, match=r"agent_ids: got \[0, 1, 2\]"):
        sac.load_state_dict(make_agent(SACConfig(), 3, seed=0).state_dict())
