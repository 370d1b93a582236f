"""The ServerApp's rounds through Flower strategies (server.strategy over server.aggregation's rule):
FedAvg is the local engine's mean, a robust rule keeps one poisoning node inside the honest replies'
range, central DP clips.

The replies go through FleetStrategy.aggregate_train, the path of a round: the reply check
(server.replies.usable_replies) before the rule; a poisoned reply that passes the check (finite, |weights| within
server.replies.MAX_ABS_WEIGHT) is what a robust rule is for; an absurd or non-finite one never
reaches the strategy.
"""

from __future__ import annotations

import numpy as np
import pytest
from server_helpers import round_of

from common.fedavg import fedavg
from common.run_spec import RunSpec
from server.aggregation import make_rule, named_arrays
from server.replies import MAX_ABS_WEIGHT
from server.strategy import FleetStrategy

HONEST, SHAPES = 7, {"actor.w": (1, 6, 4), "q1.b": (1, 8)}


def honest_uploads(seed: int = 0) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    center = {name: rng.normal(0, 0.1, shape).astype(np.float32) for name, shape in SHAPES.items()}
    return [{name: (c + rng.normal(0, 0.01, c.shape)).astype(np.float32) for name, c in center.items()}
            for _ in range(HONEST)]


@pytest.fixture
def global_model(tmp_path, run_identity):
    """The global model one round of `cfg`'s FleetStrategy makes of `uploads` (its checkpoint in tmp_path)."""
    def make(cfg: RunSpec, uploads: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray] | None:
        strategy = FleetStrategy(cfg.model_copy(update={"out_dir": str(tmp_path)}), make_rule(cfg))
        strategy.global_arrays = {name: np.zeros(shape, np.float32) for name, shape in SHAPES.items()}
        arrays, _ = strategy.aggregate_train(1, round_of(uploads))
        return named_arrays(arrays) if arrays is not None else None

    return make


def inside(model: dict[str, np.ndarray], honest: list[dict[str, np.ndarray]]) -> bool:
    return all(np.all((model[n] >= np.min([u[n] for u in honest], axis=0))
                      & (model[n] <= np.max([u[n] for u in honest], axis=0))) for n in SHAPES)


def test_the_fedavg_strategy_is_the_local_engines_mean_bit_for_bit(global_model):
    uploads = honest_uploads()
    model = global_model(RunSpec(num_evs=HONEST), uploads)
    expected = fedavg(uploads)  # the local engine's average (fedv2g.engine)
    assert model is not None
    assert all(model[n].dtype == np.float32 and np.array_equal(model[n], expected[n]) for n in SHAPES)


POISON = 0.5 * MAX_ABS_WEIGHT  # finite and within the weight bound: the reply check lets it through


@pytest.mark.parametrize(("strategy", "extra"), [
    ("fedmedian", {}), ("fedtrimmedavg", {"trim-beta": 0.2}), ("krum", {"byzantine-nodes": 1}),
    ("bulyan", {"byzantine-nodes": 1}),
])
def test_one_poisoning_node_stays_inside_the_honest_range_under_a_robust_rule(global_model, strategy, extra):
    honest = honest_uploads()
    poisoned = honest + [{n: np.full(shape, POISON, np.float32) for n, shape in SHAPES.items()}]
    cfg = RunSpec.from_flower({"strategy": strategy, "num-evs": len(poisoned), **extra})
    model = global_model(cfg, poisoned)
    assert model is not None and inside(model, honest)
    # the same reply under FedAvg: the rule, not the reply check, is what kept it out
    plain = global_model(RunSpec(num_evs=len(poisoned)), poisoned)
    assert plain is not None and not inside(plain, honest)


@pytest.mark.parametrize("bad", [3e38, np.inf, np.nan])
def test_under_fedavg_an_absurd_or_non_finite_reply_is_refused(global_model, bad):
    honest = honest_uploads()
    poisoned = honest + [{n: np.full(shape, bad, np.float32) for n, shape in SHAPES.items()}]
    model = global_model(RunSpec(num_evs=len(poisoned)), poisoned)
    expected = fedavg(honest)
    assert model is not None and all(np.array_equal(model[n], expected[n]) for n in SHAPES)


@pytest.mark.parametrize(("strategy", "f", "evs"), [("krum", 1, 4), ("bulyan", 1, 6), ("bulyan", 2, 10)])
def test_a_robust_rule_needs_enough_evs_for_the_nodes_it_withstands(strategy, f, evs):
    with pytest.raises(ValueError, match=f"strategy {strategy} with byzantine-nodes = {f} needs at least"):
        RunSpec.from_flower({"strategy": strategy, "byzantine-nodes": f, "num-evs": evs})


def test_bulyan_with_too_few_replies_makes_no_model(global_model):
    """A round where fewer EVs replied than Bulyan needs: no global model (the ServerApp keeps the last one)."""
    cfg = RunSpec.from_flower({"strategy": "bulyan", "byzantine-nodes": 1, "num-evs": 7})
    assert global_model(cfg, honest_uploads()[:5]) is None


@pytest.mark.slow
def test_a_run_with_central_dp_clips_each_round_from_the_first_model_the_nodes_report(tmp_path):
    """Real processes (grid, SuperLink, 3 SuperNodes, ServerApp): server-side DP clipping needs the
    model each EV starts from also in round 0; the ServerApp asks the nodes for it (ClientApp query),
    and the round-0 global model lies within the clipping norm of it (noise 0: the mean of updates
    clipped to a norm has at most that norm)."""
    from client.agents.config import run_agent_config
    from client.training import first_global_model
    from fedv2g.loopback_launcher import launch_local

    clip = 0.05
    run = RunSpec(num_evs=3, num_server_rounds=1, episodes_per_round=2, gradient_steps=4, learning_starts=24,
                  batch_size=16, dp_clipping_norm=clip, first_slot_deadline_s=150.0)
    assert launch_local(run, tmp_path, timeout_s=600) == 0, (tmp_path / "logs" / "flwr-run.log").read_text()[-3000:]
    first = first_global_model(run_agent_config(run), run.seed)
    with np.load(tmp_path / "server" / "global-round-000.npz") as saved:
        moved = np.sqrt(sum(float(np.sum((saved[n].astype(np.float64) - first[n]) ** 2)) for n in first))
        assert sorted(saved.files) == sorted(first)
    assert 0 < moved <= clip * (1 + 1e-5), moved  # learning moved it; clipping bounded how far
