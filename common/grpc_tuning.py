"""gRPC core settings for the processes that hold a client channel (EVs, SuperNodes, launchers).

`GRPC_EXPERIMENTS=-event_engine_client` makes gRPC core connect its client channels with iomgr's
TCP client, as it did before EventEngine became the default, instead of EventEngine's. Each
message then reaches the Python thread that waits on it with fewer thread hand-offs. That matters
when 30 EV processes take turns on 2 cores, since every wake-up lands on a cold cache. Measured
with 2 CPU cores (grpcio 1.86, 30 processes, bench.transport_floor's barrier): with its asyncio clients,
8.7 -> 4.7 context switches and 0.46 -> 0.28 ms CPU per client per round; with the clients made
sync stream clients (RemoteGridLink's transport then; a one-off variant), 10.4 -> 6.9 and 0.38 -> 0.32. In
bench.distributed, planned schedule, three interleaved pairs gave slot p50 24.6/30.2/39.6 ms
without it and 21.7/24.1/35.8 ms with it (EV play CPU 18.1/21.5/26.8 -> 15.7/17.8/25.1 ms per
slot for 30 EVs). Servers are not affected: the setting only concerns client connections.

gRPC core reads the variable once, when it starts (the first channel or server of the process),
so launchers put it in their children's environment (`client_env`: `fedv2g launch`, the benches),
deploy/compose.py writes it into each SuperNode's environment, and RemoteGridLink sets it in its own
process before it opens its channel (`tune_this_process`). That last one only helps a process whose
gRPC has not started yet (the benches' EVs); a Flower ClientApp has already talked gRPC to its
SuperNode, so an EV started by hand needs the variable in its SuperNode's environment (README).
A value the user set wins over `client_env` and `tune_this_process`; GRPC_EXPERIMENTS="" gives
gRPC's defaults. gRPC logs "Unknown experiment" at start-up if a later version drops this
experiment; tests/test_common_grpc_tuning.py fails on that, so that it is noticed and removed here.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, MutableMapping

CLIENT_ENV: dict[str, str] = {"GRPC_EXPERIMENTS": "-event_engine_client"}


def client_env(base: Mapping[str, str]) -> dict[str, str]:
    """`base` (an environment) with CLIENT_ENV added where `base` does not set the variable itself."""
    return {**CLIENT_ENV, **base}


def tune_this_process(environ: MutableMapping[str, str] | None = None) -> None:
    """Add CLIENT_ENV to this process's environment where unset (takes effect if gRPC has not started)."""
    env = os.environ if environ is None else environ
    for key, value in CLIENT_ENV.items():
        env.setdefault(key, value)
