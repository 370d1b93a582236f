"""Replay buffer: FIFO storage per agent, seeded sampling, shape errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from client.agents import ReplayBuffer


def add(buf: ReplayBuffer, value: float) -> None:
    n = buf.n_agents
    obs = np.full((n, 53), value, np.float32) + np.arange(n, dtype=np.float32)[:, None] * 1000
    buf.add(obs, np.full((n, 1), value, np.float32), np.full(n, value, np.float32), obs + 0.5, np.zeros(n, np.float32))


def test_fifo_overwrites_oldest_and_rows_belong_to_their_agent() -> None:
    buf = ReplayBuffer(2, 53, 1, capacity=4, seeds=[0, 1])
    for v in range(6):
        add(buf, float(v))
    assert (len(buf), buf.pos) == (4, 2)
    assert sorted(buf.rewards[0].tolist()) == [2.0, 3.0, 4.0, 5.0]
    batch = buf.sample(64)
    assert batch.obs.shape == (2, 64, 53) and batch.actions.shape == (2, 64, 1)
    assert batch.rewards.shape == (2, 64) and batch.dones.shape == (2, 64) and batch.obs.dtype == torch.float32
    # agent 1's rows come from agent 1's storage only, and each transition stays intact
    assert torch.all(batch.obs[1, :, 0] >= 1000) and torch.all(batch.obs[0, :, 0] < 1000)
    torch.testing.assert_close(batch.next_obs, batch.obs + 0.5)
    torch.testing.assert_close(batch.obs[0, :, 0], batch.rewards[0])


def test_sampling_is_seeded_and_uniform_over_filled_part() -> None:
    def draw(seed: int) -> torch.Tensor:
        buf = ReplayBuffer(1, 53, 1, capacity=100, seeds=[seed])
        for v in range(10):
            add(buf, float(v))
        return buf.sample(2000).rewards

    a, b, c = draw(3), draw(3), draw(4)
    assert torch.equal(a, b) and not torch.equal(a, c)
    counts = torch.bincount(a.flatten().long(), minlength=10)
    assert counts.min() > 140  # ~200 each; never outside the 10 stored transitions
    assert a.max() <= 9


def test_bad_shapes_and_empty_buffer_are_named() -> None:
    buf = ReplayBuffer(3, 53, 1, capacity=10, seeds=[0, 1, 2])
    with pytest.raises(ValueError, match="empty"):
        buf.sample(4)
    with pytest.raises(ValueError, match=r"'rewards' has shape \(2,\), expected \(3,\)"):
        buf.add(np.zeros((3, 53)), np.zeros((3, 1)), np.zeros(2), np.zeros((3, 53)), np.zeros(3))
    with pytest.raises(ValueError, match="seeds: got 2 seeds for n_agents=3"):
        ReplayBuffer(3, 53, 1, capacity=10, seeds=[0, 1])
