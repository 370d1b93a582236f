"""Running the grid service in this process: a GridClock behind an asyncio gRPC server (its message
size limit, keepalive and TLS), with the grid's secret read from its file, until SIGINT/SIGTERM or
until the process that started it is gone. `fedv2g grid serve` calls it with grid.serve_options's settings.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import threading
import time
from pathlib import Path

import grpc

from common.run_spec import GRID_PORT
from grid.clock import GridClock
from grid.physics.network import load_case
from grid.price_schedule import PriceSchedule
from grid.service import MAX_REQUEST_BYTES, GridServicer, generic_handler
from grid.service_config import GridServiceConfig

log = logging.getLogger("fedv2g.grid")
# HTTP/2 BDP probing pings the peer after data frames to size the flow-control window: with one
# small message per EV per slot it only adds ping round trips (wake-ups on both sides).
CHANNEL_OPTIONS: list[tuple[str, int]] = [("grpc.http2.bdp_probe", 0)]
# Keepalive. The EVs ping every 15 s, with or without a call open (client.envs.remote_grid.KEEPALIVE_TIME_MS):
# gRPC's default policy takes pings more often than every 5 minutes without data for abuse and ends
# the connection after 2 (GOAWAY "too_many_pings": an EV that waits a minute for a slot is cut off),
# so the grid permits one every 10 s. gRPC core's key for that received-ping limit is
# "grpc.http2.min_ping_interval_without_data_ms" (its GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_...);
# a key it does not know is ignored without a word. The grid pings each connection every
# 20 s too (unanswered for 20 s: closed), so that an EV cut off without a FIN has its streams closed,
# its place among grid.service.MAX_STREAMS_PER_EV freed and Health's counts right within 40 s, not when TCP gives up
# (the answer's wait is set twice over, as client.envs.remote_grid explains).
SERVER_KEEPALIVE_TIME_MS, SERVER_KEEPALIVE_TIMEOUT_MS = 20_000, 20_000
KEEPALIVE_OPTIONS: list[tuple[str, int]] = [
    ("grpc.http2.min_ping_interval_without_data_ms", 10_000), ("grpc.keepalive_permit_without_calls", 1),
    ("grpc.keepalive_time_ms", SERVER_KEEPALIVE_TIME_MS), ("grpc.keepalive_timeout_ms", SERVER_KEEPALIVE_TIMEOUT_MS),
    ("grpc.http2.ping_timeout_ms", SERVER_KEEPALIVE_TIMEOUT_MS), ("grpc.http2.max_pings_without_data", 0),
]


def read_secret(path: str | Path | None) -> bytes | None:
    """The grid's secret, read from its file (None without one); ValueError for one under 16 bytes."""
    if path is None:
        return None
    secret = Path(path).read_bytes().strip()
    if len(secret) < 16:
        raise ValueError(f"secret file {path} holds {len(secret)} bytes; use at least 16 random bytes")
    return secret


async def serve(
    config: GridServiceConfig,
    *,
    host: str = "127.0.0.1",
    port: int = GRID_PORT,
    secret: bytes | None = None,
    prices: PriceSchedule,
    tls: tuple[bytes, bytes, bytes | None] | None = None,
    ready: asyncio.Event | None = None,
) -> None:
    """Run the grid service until cancelled (SIGINT/SIGTERM stop it cleanly)."""
    world = GridClock(load_case(config.case), config, secret)
    server = grpc.aio.server(options=[("grpc.so_reuseport", 0), ("grpc.max_receive_message_length", MAX_REQUEST_BYTES),
                                      *CHANNEL_OPTIONS, *KEEPALIVE_OPTIONS])
    mtls = tls is not None and tls[2] is not None
    server.add_generic_rpc_handlers((generic_handler(GridServicer(world, prices, cert_identity=mtls)),))
    address = f"{host}:{port}"
    try:
        if tls is None:
            bound = server.add_insecure_port(address)
        else:
            key, cert, client_ca = tls
            creds = grpc.ssl_server_credentials([(key, cert)], root_certificates=client_ca,
                                                 require_client_auth=client_ca is not None)
            bound = server.add_secure_port(address, creds)
    except RuntimeError as exc:  # grpcio raises where older versions returned 0
        raise OSError(f"grid service cannot listen on {address} (in use, or not an address of this "
                      f"machine): {exc}") from None
    if bound == 0:
        raise OSError(f"grid service cannot listen on {address} (in use, or not an address of this machine)")
    await server.start()
    channel = "mTLS" if mtls else ("TLS" if tls is not None else "plaintext")
    log.info("grid service on %s (%s): %s, %d EVs per episode, %d slots, solver %s%s", address, channel, config.case,
             config.num_evs, config.slots_per_episode, config.solver, "" if secret else " (no credentials: open)")
    if ready is not None:
        ready.set()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):  # not the main thread
            loop.add_signal_handler(sig, stop.set)
    try:
        await stop.wait()
    finally:
        await server.stop(grace=1.0)


def stop_with_parent(parent_pid: int, poll_s: float = 1.0) -> None:
    """SIGTERM this process (serve's clean stop) once `parent_pid` is no longer its parent: the process
    that started it has ended, however it ended (a SIGKILL too), and this one was handed to another."""
    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        log.warning("the process that started this grid (pid %d) is gone: stopping", parent_pid)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()
