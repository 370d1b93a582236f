"""FedAvg: averages correctly, over clients and over a batched agent's axis, and touches nothing else."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from client.agents import SACAgent, SACConfig, TD3Config, make_agent
from common.fedavg import fedavg, fedavg_agent_axis

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_uniform_mean_is_the_papers_average() -> None:
    rng = np.random.default_rng(0)
    clients = [{"w": rng.standard_normal((1, 3, 2)).astype(np.float32), "b": rng.standard_normal(2)} for _ in range(5)]
    out = fedavg(clients)
    np.testing.assert_allclose(out["w"], np.mean([c["w"] for c in clients], axis=0), rtol=1e-6)
    np.testing.assert_allclose(out["b"], np.mean([c["b"] for c in clients], axis=0), rtol=1e-12)
    assert out["w"].dtype == np.float32 and out["b"].dtype == np.float64


def test_weighted_mean() -> None:
    clients = [{"x": np.array([0.0, 2.0])}, {"x": np.array([4.0, 6.0])}]
    np.testing.assert_allclose(fedavg(clients, weights=[3, 1])["x"], [1.0, 3.0])
    np.testing.assert_allclose(fedavg(clients, weights=[0, 1])["x"], [4.0, 6.0])


def test_single_client_is_identity() -> None:
    x = {"a": np.arange(6, dtype=np.float32).reshape(2, 3)}
    np.testing.assert_array_equal(fedavg([x])["a"], x["a"])


@pytest.mark.parametrize(
    ("clients", "weights", "message"),
    [
        ([], None, "empty"),
        ([{"a": np.zeros(2)}, {"b": np.zeros(2)}], None, r"client 1 differs .* missing \['a'\], extra \['b'\]"),
        ([{"a": np.zeros(2)}, {"a": np.zeros(3)}], None, r"'a' of client 1 has shape \(3,\), client 0's is \(2,\)"),
        ([{"a": np.zeros(2)}], [1.0, 2.0], "2 entries for 1 clients"),
        ([{"a": np.zeros(2)}, {"a": np.zeros(2)}], [-1.0, 2.0], ">= 0"),
        ([{"a": np.zeros(2)}, {"a": np.zeros(2)}], [0.0, 0.0], "not all 0"),
    ],
)
def test_bad_input_names_the_problem(clients, weights, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        fedavg(clients, weights)


def test_agent_axis_average_is_broadcast_to_every_agent() -> None:
    x = {"w": np.arange(12, dtype=np.float32).reshape(4, 3), "b": np.arange(4, dtype=np.float32).reshape(4, 1)}
    out = fedavg_agent_axis(x)
    assert out["w"].shape == (4, 3)
    np.testing.assert_array_equal(out["w"], np.tile(x["w"].mean(0), (4, 1)))
    np.testing.assert_array_equal(out["b"], np.full((4, 1), 1.5, np.float32))


def test_agent_axis_equals_server_average_of_one_agent_clients_bit_for_bit() -> None:
    """A local 5-agent round and 5 one-agent Flower clients averaged on a server agree exactly."""
    cfg = SACConfig()
    batched = SACAgent(cfg, 5, seed=4)
    clients = [SACAgent(cfg, [i], seed=4).federated_arrays() for i in range(5)]
    server = fedavg(clients)
    local = fedavg_agent_axis(batched.federated_arrays())
    for k, v in server.items():
        for i in range(5):
            np.testing.assert_array_equal(local[k][i : i + 1], v)


def _train(agent, steps: int = 20) -> None:
    rng = np.random.default_rng(0)
    n = agent.n_agents
    for _ in range(steps):
        obs = rng.standard_normal((n, 53), dtype=np.float32)
        agent.replay.add(obs, agent.act(obs), rng.standard_normal(n, dtype=np.float32), obs, np.zeros(n, np.float32))
    for _ in range(2):
        agent.update(agent.sample_batch())


def test_round_averages_actor_and_critics_and_leaves_the_rest_alone() -> None:
    agent = SACAgent(SACConfig(batch_size=16), 3, seed=0)
    _train(agent)
    before = {k: v.clone() for k, v in agent.nets.state_dict().items()}
    opt_before = {
        k: [s["exp_avg"].clone() for s in o.state_dict()["state"].values()] for k, o in agent.optimizers.items()
    }
    arrays = agent.federated_arrays()
    assert sorted({k.split(".")[0] for k in arrays}) == ["actor", "critic1", "critic2"]

    agent.set_federated_arrays(fedavg_agent_axis(arrays))

    after = agent.nets.state_dict()
    for k, v in after.items():
        if k.split(".")[0] in ("actor", "critic1", "critic2"):
            mean = before[k].double().mean(0, keepdim=True).float()
            torch.testing.assert_close(v, mean.expand_as(v), rtol=1e-6, atol=1e-7, msg=k)
            assert not torch.equal(v, before[k]), f"{k} was not averaged"
        else:  # temperature and target critics stay local
            assert torch.equal(v, before[k]), f"{k} must not change"
    for k, o in agent.optimizers.items():
        for a, b in zip(opt_before[k], [s["exp_avg"] for s in o.state_dict()["state"].values()], strict=True):
            assert torch.equal(a, b), f"optimizer {k} state changed"


def test_sync_targets_copies_averaged_critics_into_targets() -> None:
    agent = make_agent(TD3Config(batch_size=16), 2, seed=1)
    _train(agent)
    agent.set_federated_arrays(fedavg_agent_axis(agent.federated_arrays()), sync_targets=True)
    for online, target in agent.TARGETS:
        for (k, a), (_, b) in zip(
            agent.nets[online].state_dict().items(), agent.nets[target].state_dict().items(), strict=True
        ):
            assert torch.equal(a, b), f"{target}.{k}"


def test_set_federated_arrays_rejects_wrong_names_and_shapes() -> None:
    agent = SACAgent(SACConfig(), 2, seed=0)
    arrays = agent.federated_arrays()
    bad = dict(arrays)
    bad["actor.mu.weight"] = np.zeros((2, 64, 1), np.float32)
    with pytest.raises(ValueError, match=r"'actor\.mu\.weight' has shape \(2, 64, 1\).*\(2, 128, 1\)"):
        agent.set_federated_arrays(bad)
    del bad["actor.mu.weight"]
    with pytest.raises(ValueError, match=r"missing tensors \['actor\.mu\.weight'\]"):
        agent.set_federated_arrays(bad)
