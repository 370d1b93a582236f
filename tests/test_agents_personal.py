"""fedsac-per (FedPer): every layer but the output layers is averaged; each EV keeps its own heads."""

from __future__ import annotations

import numpy as np

from client.agents import make_agent
from client.training import algo_spec
from common.ev_config import EVWorldConfig
from common.fedavg import fedavg_agent_axis
from fedv2g.engine import LocalEngine, TrainConfig


def test_heads_are_the_output_layers_of_actor_and_critics():
    agent = make_agent(TrainConfig(algo="fedsac-per").agent_config(), [0, 1], seed=0)
    assert agent.head_keys() == {f"{net}.{head}.{p}" for net, head in (("actor", "mu"), ("actor", "log_std"),
                                                                       ("critic1", "q"), ("critic2", "q"))
                                 for p in ("weight", "bias")}
    assert algo_spec("fedsac-per").federated and algo_spec("fedsac-per").personal_heads
    assert not algo_spec("fedsac").personal_heads


def test_a_personalised_federation_keeps_each_evs_heads_and_averages_the_rest(tmp_path):
    base = EVWorldConfig()
    world = base.model_copy(update={"fleet": base.fleet.model_copy(update={"n_evs": 3})})
    cfg = TrainConfig(algo="fedsac-per", seed=1, rounds=1, episodes_per_round=2, world=world,
                      loop={"learning_starts": 24, "gradient_steps_per_episode": 2}, agent={"batch_size": 16})
    engine = LocalEngine(cfg, tmp_path / "run", progress=False)
    engine.train()
    arrays, heads = engine.agent.federated_arrays(), engine.agent.head_keys()
    for k, v in arrays.items():
        same = all(np.array_equal(v[0], v[i]) for i in range(1, v.shape[0]))
        assert same == (k not in heads), k  # averaged layers equal on every EV, heads differ
    # and what was kept is what each EV trained, not the mean
    mean = fedavg_agent_axis(arrays)
    assert any(not np.allclose(arrays[k], mean[k]) for k in heads)
