"""Let Flower's Simulation Engine run every EV's ClientApp at the same time.

The grid's per-slot barrier needs all EVs of an episode stepping together. Flower 1.42's
simulation runtime drives its Ray actors from a `ThreadPoolExecutor()` of Python's default size,
min(32, cpu_count + 4) (6 threads on 2 cores), and no config key changes it: with 30 EVs, 24 of
them would wait for the first 6 to finish their whole round. This raises the pool's size.

It reaches into Flower's internals (flwr/server/superlink/fleet/vce/vce_api.py), so it applies
only to the Flower release it was written for and says so otherwise; tests/test_simulation.py
checks that it still works. It runs in the simulation process, which imports the ServerApp (in a
thread) while it is still starting Ray, before the runtime creates its thread pool, and has imported
the runtime's module by then (flwr.simulation.run_simulation does at its top). Any other process
(a distributed run's ServerApp) has not, and is left alone: importing the runtime costs it about 2 s.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
from concurrent.futures import ThreadPoolExecutor

PATCHED_FOR = "1.42.0"
DEFAULT_WORKERS = 256
log = logging.getLogger("fedv2g.server")


VCE_API = "flwr.server.superlink.fleet.vce.vce_api"


def widen_simulation_thread_pool(workers: int | None = None) -> bool:
    """Give the simulation runtime `workers` threads (env FEDV2G_SIM_WORKERS, default 256), in the Simulation
    Engine's process only (the one that has imported its runtime)."""
    if VCE_API not in sys.modules:
        return False
    import flwr

    if flwr.__version__ != PATCHED_FOR:
        log.warning("flwr %s: the simulation thread-pool patch was written for %s and is not applied; "
                    "at most min(32, cpus + 4) ClientApps will run at once", flwr.__version__, PATCHED_FOR)
        return False
    from flwr.server.superlink.fleet.vce import vce_api

    n = workers or int(os.environ.get("FEDV2G_SIM_WORKERS", DEFAULT_WORKERS))
    vce_api.ThreadPoolExecutor = functools.partial(ThreadPoolExecutor, max_workers=n)  # type: ignore[attr-defined,misc]
    return True
