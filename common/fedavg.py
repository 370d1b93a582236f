"""Federated averaging (FedAvg) of named arrays: the one aggregation both the local engine and the Flower
server use (Algorithm 2: theta_G^k = 1/N sum_i theta_i^k, phi_G = 1/N sum_i phi_i).

numpy only, so that the server process never imports torch.

What is averaged (chosen by the agents' ``federated_arrays()``, documented here because FedAvg is where
it matters): the actor phi and both critics theta^1, theta^2 -- exactly what Algorithm 2 uploads.
Not averaged, kept local:
* the temperature alpha_i -- Algorithm 2 line 4 updates alpha locally and line 5 uploads only theta, phi;
  each EV's entropy level stays tuned to its own driver;
* the target critics theta_hat_i^k -- not in the upload list; they keep tracking the (now global) critic
  through the soft update tau, which avoids a jump in the bootstrap target right after a round
  (``set_federated_arrays(..., sync_targets=True)`` copies the averaged critics in instead);
* optimizer (Adam) state and the replay buffer -- local training state, not model parameters; sending
  Adam moments would triple the payload and the replay buffer is the private data FL exists to keep.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

NamedArrays = dict[str, np.ndarray]


def fedavg(
    list_of_named_arrays: Sequence[Mapping[str, np.ndarray]], weights: Sequence[float] | None = None
) -> NamedArrays:
    """Weighted mean, name by name, of the clients' arrays; ``weights=None`` is the paper's uniform 1/N.

    Accumulates in float64 in client order (so the result is reproducible bit for bit and the same in
    the local engine and on the Flower server) and returns each array in its input dtype.
    """
    if len(list_of_named_arrays) == 0:
        raise ValueError("fedavg: list_of_named_arrays is empty; need at least one client's arrays")
    n = len(list_of_named_arrays)
    if weights is None:
        w = np.ones(n, np.float64)
    else:
        w = np.asarray(weights, np.float64)
        if w.shape != (n,):
            raise ValueError(f"fedavg: weights has {w.size} entries for {n} clients")
        if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise ValueError(f"fedavg: weights must be finite, >= 0 and not all 0, got {w.tolist()}")
    first = list_of_named_arrays[0]
    names = list(first)
    for k, arrays in enumerate(list_of_named_arrays[1:], start=1):
        if set(arrays) != set(names):
            missing, extra = sorted(set(names) - set(arrays)), sorted(set(arrays) - set(names))
            raise ValueError(f"fedavg: client {k} differs from client 0: missing {missing}, extra {extra}")
    total = w.sum()
    out: NamedArrays = {}
    for name in names:
        ref = np.asarray(first[name])
        acc = np.zeros(ref.shape, np.float64)
        for k, arrays in enumerate(list_of_named_arrays):
            arr = np.asarray(arrays[name])
            if arr.shape != ref.shape:
                raise ValueError(
                    f"fedavg: array '{name}' of client {k} has shape {arr.shape}, client 0's is {ref.shape}"
                )
            acc += w[k] * arr
        out[name] = (acc / total).astype(ref.dtype)
    return out


def fedavg_agent_axis(named_arrays: Mapping[str, np.ndarray], weights: Sequence[float] | None = None) -> NamedArrays:
    """FedAvg over the leading agent axis of a batched agent, broadcast back to every agent.

    Splits each (N, ...) array into N one-agent clients of shape (1, ...) -- what N = 1 Flower clients
    upload -- averages them with ``fedavg`` and repeats the mean N times, so a local fleet run and a
    distributed run apply the same arithmetic.
    """
    if not named_arrays:
        raise ValueError("fedavg_agent_axis: no arrays given")
    sizes = {name: np.shape(a)[0] if np.ndim(a) else None for name, a in named_arrays.items()}
    n_set = set(sizes.values())
    if len(n_set) != 1 or None in n_set:
        raise ValueError(f"fedavg_agent_axis: arrays must share one leading agent axis, got sizes {sizes}")
    n = n_set.pop()
    assert n is not None
    clients = [{name: np.asarray(a)[i : i + 1] for name, a in named_arrays.items()} for i in range(n)]
    mean = fedavg(clients, weights)
    return {name: np.repeat(a, n, axis=0) for name, a in mean.items()}
