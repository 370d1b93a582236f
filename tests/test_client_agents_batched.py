"""The agent-axis code with N agents computes exactly what N separate one-agent objects compute."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from client.agents import DDPGConfig, DiscreteSACConfig, SACConfig, TD3Config, make_agent

pytestmark = pytest.mark.usefixtures("one_torch_thread")


N, STEPS, UPDATES = 4, 40, 3
CONFIGS = [SACConfig(batch_size=64, buffer_size=64), DiscreteSACConfig(batch_size=64, buffer_size=64),
           DDPGConfig(batch_size=64), TD3Config(batch_size=64)]


def transitions(seed: int = 0) -> list[tuple[np.ndarray, ...]]:
    """STEPS fleet transitions for N agents (rows = agents)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(STEPS):
        obs = rng.standard_normal((N, 53), dtype=np.float32)
        act = rng.uniform(-0.2, 1.0, (N, 1)).astype(np.float32)
        rew = rng.standard_normal(N, dtype=np.float32)
        nxt = rng.standard_normal((N, 53), dtype=np.float32)
        done = (rng.random(N) < 0.1).astype(np.float32)
        out.append((obs, act, rew, nxt, done))
    return out


def run(agent, rows: list[int], data) -> list[dict[str, np.ndarray]]:
    """Act (stochastic), store the given rows' transitions, update UPDATES times."""
    actions = []
    for obs, act, rew, nxt, done in data:
        actions.append(agent.act(obs[rows]))
        agent.replay.add(obs[rows], act[rows], rew[rows], nxt[rows], done[rows])
    metrics = [agent.update(agent.sample_batch()) for _ in range(UPDATES)]
    return [{"actions": np.stack(actions)}, *metrics]


def weights(agent) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in agent.nets.state_dict().items()}


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: c.algo)
def test_batched_equals_separate_agents(config) -> None:
    data = transitions()
    batched = make_agent(config, list(range(N)), seed=11)
    singles = [make_agent(config, [i], seed=11) for i in range(N)]

    # same initial weights, row i == agent i alone
    wb = weights(batched)
    for i, single in enumerate(singles):
        for k, v in weights(single).items():
            assert torch.equal(wb[k][i : i + 1], v), f"initial {k} of agent {i}"

    out_b = run(batched, list(range(N)), data)
    outs = [run(s, [i], data) for i, s in enumerate(singles)]

    for i, out_s in enumerate(outs):
        np.testing.assert_array_equal(out_b[0]["actions"][:, i], out_s[0]["actions"][:, 0], err_msg="actions")
        for mb, ms in zip(out_b[1:], out_s[1:], strict=True):
            for k in mb:
                np.testing.assert_allclose(mb[k][i : i + 1], ms[k], rtol=1e-5, atol=1e-6, err_msg=k)
    wb = weights(batched)
    for i, single in enumerate(singles):
        for k, v in weights(single).items():
            torch.testing.assert_close(wb[k][i : i + 1], v, rtol=1e-5, atol=1e-6, msg=f"{k} of agent {i}")

    # and the next batches agree too: agent i's replay sampling does not depend on N
    nb = batched.sample_batch()
    for i, single in enumerate(singles):
        sb = single.sample_batch()
        for field in ("obs", "actions", "rewards", "next_obs", "dones"):
            assert torch.equal(getattr(nb, field)[i : i + 1], getattr(sb, field)), field


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: c.algo)
def test_chunk_size_does_not_change_the_result(config) -> None:
    data = transitions(1)
    agents = [make_agent(config, N, seed=5, chunk_size=c) for c in (1, 3, N)]
    for a in agents:
        run(a, list(range(N)), data)
    ref = weights(agents[-1])
    for a in agents[:-1]:
        for k, v in weights(a).items():
            torch.testing.assert_close(v, ref[k], rtol=1e-5, atol=1e-6, msg=f"chunk {a.chunk_size}: {k}")


def test_agent_result_does_not_depend_on_its_neighbours() -> None:
    """Agent 7 trained beside agents {0, 3} or alone ends with the same weights."""
    cfg = SACConfig(batch_size=32)
    data = transitions(2)
    pair = make_agent(cfg, [3, 7], seed=2)
    alone = make_agent(cfg, [7], seed=2)
    run(pair, [0, 1], data)
    run(alone, [1], data)
    for k, v in weights(alone).items():
        torch.testing.assert_close(weights(pair)[k][1:2], v, rtol=1e-5, atol=1e-6, msg=k)


def test_different_agent_ids_get_different_weights() -> None:
    a, b = make_agent(SACConfig(), [0], seed=0), make_agent(SACConfig(), [1], seed=0)
    assert not torch.equal(a.actor.mu.weight, b.actor.mu.weight)
