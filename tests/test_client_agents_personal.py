"""fedsac-per (FedPer): every layer but the output layers is averaged; each EV keeps its own heads."""

from __future__ import annotations

import numpy as np

from client.agents import make_agent
from client.agents.config import run_agent_config
from common.algorithms import algorithm
from common.fedavg import fedavg_agent_axis
from common.run_spec import RunSpec
from fedv2g.engine import LocalEngine


def test_heads_are_the_output_layers_of_actor_and_critics():
    agent = make_agent(run_agent_config(RunSpec(algo="fedsac-per")), [0, 1], seed=0)
    assert agent.head_keys() == {f"{net}.{head}.{p}" for net, head in (("actor", "mu"), ("actor", "log_std"),
                                                                       ("critic1", "q"), ("critic2", "q"))
                                 for p in ("weight", "bias")}
    assert algorithm("fedsac-per").federated and algorithm("fedsac-per").personal_heads
    assert not algorithm("fedsac").personal_heads


def test_a_personalised_federation_keeps_each_evs_heads_and_averages_the_rest(tmp_path):
    cfg = RunSpec(algo="fedsac-per", seed=1, num_server_rounds=1, episodes_per_round=2, num_evs=3,
                  learning_starts=24, gradient_steps=2, batch_size=16)
    engine = LocalEngine(cfg, tmp_path / "run", progress=False)
    engine.train()
    arrays, heads = engine.agent.federated_arrays(), engine.agent.head_keys()
    for k, v in arrays.items():
        same = all(np.array_equal(v[0], v[i]) for i in range(1, v.shape[0]))
        assert same == (k not in heads), k  # averaged layers equal on every EV, heads differ
    # and what was kept is what each EV trained, not the mean
    mean = fedavg_agent_axis(arrays)
    assert any(not np.allclose(arrays[k], mean[k]) for k in heads)
