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

The strategies see only replies that server.replies accepted (validated, one per EV, in EV order),
rebuilt as the plain records Flower's strategies read: the EV's named arrays under "arrays" and an
equal weight (the paper's FedAvg is the uniform 1/N mean). The rule is applied to every averaged
array (actor and critics) name by name; each one treats the entries of an array independently, or
(Krum, Bulyan) as one vector over all arrays, so the packed wire format plays no part.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from flwr.app import Array, ArrayRecord, ConfigRecord, Message, MetricRecord, RecordDict
from flwr.serverapp import Grid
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
from common.run_config import FlowerRunConfig

NamedArrays = dict[str, np.ndarray]
WEIGHT_KEY = "num-examples"  # Flower's key of a reply's weight; every EV weighs the same


class Float64FedAvg(FedAvg):
    """Flower's FedAvg whose mean is common.fedavg's (float64 accumulation in EV order, each array
    back in its dtype), so the distributed average is the local engine's bit for bit."""

    def aggregate_train(self, server_round: int, replies: Iterable[Message],
                        ) -> tuple[ArrayRecord | None, MetricRecord | None]:
        valid = [m for m in replies if not m.has_error()]
        if not valid:
            return None, None
        weights = [float(m.content.metric_records["metrics"][WEIGHT_KEY]) for m in valid]  # type: ignore[arg-type]
        mean = fedavg([named_arrays(m.content[self.arrayrecord_key]) for m in valid], weights)
        return to_array_record(mean), MetricRecord({WEIGHT_KEY: sum(weights)})


def make_strategy(cfg: FlowerRunConfig) -> Strategy:
    """The run's Strategy. Every connected node trains each round (the paper's full participation):
    fraction 1, and no minimum of its own, since the ServerApp waits for the SuperNodes itself."""
    every_node = {"fraction_train": 1.0, "min_train_nodes": 0, "min_evaluate_nodes": 0, "min_available_nodes": 0}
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


def needs_reference(cfg: FlowerRunConfig) -> bool:
    """Whether the strategy needs the global model the EVs start a round from (server-side clipping
    clips each update, reply minus that model), also in round 0, before any average."""
    return cfg.dp_clipping_norm > 0


def train_nodes(strategy: Strategy, rnd: int, global_arrays: Mapping[str, np.ndarray] | None,
                config: Mapping[str, int], grid: Grid) -> list[int]:
    """The nodes the strategy trains this round (its configure_train, which also keeps what its
    aggregation needs: server-side clipping's global model). The ServerApp sends each its own
    message, with the model packed for the wire (common.model_wire)."""
    arrays = to_array_record(global_arrays or {})
    return sorted(m.metadata.dst_node_id for m in strategy.configure_train(rnd, arrays, ConfigRecord(dict(config)),
                                                                            grid))


def aggregate(strategy: Strategy, rnd: int, uploads: Sequence[Mapping[str, np.ndarray]]) -> NamedArrays | None:
    """The strategy's global model from the round's accepted uploads (EV order), each array in the
    uploads' dtype; None when the strategy makes none (too few replies for Bulyan, say)."""
    replies = [Message(content=RecordDict({"arrays": to_array_record(u), "metrics": MetricRecord({WEIGHT_KEY: 1})}),
                       dst_node_id=0, message_type="train") for u in uploads]
    arrays, _ = strategy.aggregate_train(rnd, replies)
    if arrays is None or not uploads:
        return None
    first = uploads[0]
    return {name: np.asarray(arrays[name].numpy(), dtype=np.asarray(first[name]).dtype) for name in first}


def named_arrays(record: ArrayRecord) -> NamedArrays:
    return {name: array.numpy() for name, array in record.items()}


def to_array_record(named: Mapping[str, np.ndarray]) -> ArrayRecord:
    return ArrayRecord({name: Array(np.ascontiguousarray(a)) for name, a in named.items()})
