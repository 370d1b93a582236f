"""Where fedv2g's own log lines go in a process that Flower runs (the ServerApp's).

Flower's runtime forwards a ServerApp's output to the SuperLink (`flwr log`, `flwr run --stream`)
and logs with its own `flwr` logger. Setting the root logger to INFO there would also print every
request of the libraries under it: httpx logs each of the runtime's log pushes, five a second, at
INFO, and `flwr`'s records would be printed twice. So only the `fedv2g` loggers get a handler.
"""

from __future__ import annotations

import logging

FORMAT = "%(asctime)s %(name)s %(message)s"


def log_fedv2g(level: int = logging.INFO) -> None:
    """Print the `fedv2g.*` loggers' records at `level` and above to stderr, once per process."""
    logger = logging.getLogger("fedv2g")
    logger.setLevel(level)
    if not any(getattr(h, "fedv2g", False) for h in logger.handlers):
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter(FORMAT))
        handler.fedv2g = True  # type: ignore[attr-defined]
        logger.addHandler(handler)
    logger.propagate = False
