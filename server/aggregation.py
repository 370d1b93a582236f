"""The round's aggregation: a Flower `Strategy` chosen by the run config.

`strategy` names Flower's aggregation rule; `dp-clipping-norm` > 0 wraps it in Flower's central
differential privacy with server-side fixed clipping (each EV's update, its weights minus the
round's global model, clipped to that L2 norm; Gaussian noise of `dp-noise-multiplier` x norm / N
on the mean):

| strategy | Flower class | what one poisoned reply can do |
|---|---|---|
| fedavg | `Float64FedAvg` (Flower's FedAvg, common.fedavg's float64 mean) | move the mean by its weights / N |
| fedmedian | `FedMedian` | nothing beyond the honest replies' range, while honest EVs are a majority |
| fedtrimmedavg | `FedTrimmedAvg(beta=trim-beta)` | nothing, while at most beta x N replies are poisoned |
| krum | `Krum(num_malicious_nodes=byzantine-nodes)` | nothing: the global model is one honest reply |
| bulyan | `Bulyan(num_malicious_nodes=byzantine-nodes)` | nothing; needs N >= 4 f + 3 replies |

The rule sees only replies that server.replies accepted (validated, one per EV, in EV order), each
holding the EV's named arrays, unpacked, under the rule's `arrayrecord_key` and an equal weight under
its `weighted_by_key` (the paper's FedAvg is the uniform 1/N mean; server.strategy.FleetStrategy
puts them there). The rule is applied to every averaged array (actor and critics) name by name; each
one treats the entries of an array independently, or (Krum, Bulyan) as one vector over all arrays,
so the packed wire format plays no part.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
from flwr.app import Array, ArrayRecord, Message, MetricRecord
from flwr.serverapp.strategy import (
    Bulyan,
    DifferentialPrivacyServerSideFixedClipping,
    FedAvg,
    FedMedian,
    FedTrimmedAvg,
    Krum,
    Strategy,
)

from common.fedavg import fedavg
from common.model_record import ARRAYS, CONFIG
from common.run_spec import RunSpec

NamedArrays = dict[str, np.ndarray]


class Float64FedAvg(FedAvg):
    """Flower's FedAvg whose mean is common.fedavg's (float64 accumulation in EV order, each array
    back in its dtype), so the distributed average is the local engine's bit for bit."""

    def aggregate_train(self, server_round: int, replies: Iterable[Message],
                        ) -> tuple[ArrayRecord | None, MetricRecord | None]:
        valid = [m for m in replies if not m.has_error()]
        if not valid:
            return None, None
        # each reply's one MetricRecord holds its weight, as Flower's FedAvg reads it
        weights = [float(next(iter(m.content.metric_records.values()))[self.weighted_by_key])  # type: ignore[arg-type]
                   for m in valid]
        mean = fedavg([named_arrays(m.content[self.arrayrecord_key]) for m in valid], weights)
        return to_array_record(mean), MetricRecord({self.weighted_by_key: sum(weights)})


def make_rule(cfg: RunSpec) -> Strategy:
    """The run's aggregation rule. Every connected node trains each round (the paper's full
    participation): fraction 1, and no minimum of its own, since server.strategy waits for the
    SuperNodes itself; no federated evaluation (the held-out test is `fedv2g evaluate`). The
    messages' keys are the run's (common.model_record), which are Flower's defaults."""
    every_node = {"fraction_train": 1.0, "fraction_evaluate": 0.0, "min_train_nodes": 0, "min_evaluate_nodes": 0,
                  "min_available_nodes": 0, "arrayrecord_key": ARRAYS, "configrecord_key": CONFIG}
    rule: Strategy
    if cfg.strategy == "fedavg":
        rule = Float64FedAvg(**every_node)
    elif cfg.strategy == "fedmedian":
        rule = FedMedian(**every_node)
    elif cfg.strategy == "fedtrimmedavg":
        rule = FedTrimmedAvg(beta=cfg.trim_beta, **every_node)
    elif cfg.strategy == "krum":
        rule = Krum(num_malicious_nodes=cfg.byzantine_nodes, **every_node)
    else:
        rule = Bulyan(num_malicious_nodes=cfg.byzantine_nodes, **every_node)
    if cfg.dp_clipping_norm > 0:
        return DifferentialPrivacyServerSideFixedClipping(rule, cfg.dp_noise_multiplier, cfg.dp_clipping_norm,
                                                          num_sampled_clients=cfg.num_evs)
    return rule


def needs_reference(cfg: RunSpec) -> bool:
    """Whether the strategy needs the global model the EVs start a round from (server-side clipping
    clips each update, reply minus that model), also in round 0, before any average."""
    return cfg.dp_clipping_norm > 0


def base_rule(rule: Strategy) -> FedAvg:
    """The FedAvg-family rule inside `rule` (central DP wraps one), whose keys the messages use."""
    inner = rule.strategy if isinstance(rule, DifferentialPrivacyServerSideFixedClipping) else rule
    assert isinstance(inner, FedAvg), type(inner)
    return inner


def named_arrays(record: ArrayRecord) -> NamedArrays:
    return {name: array.numpy() for name, array in record.items()}


def to_array_record(named: Mapping[str, np.ndarray]) -> ArrayRecord:
    return ArrayRecord({name: Array(np.ascontiguousarray(a)) for name, a in named.items()})
