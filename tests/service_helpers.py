"""Start real service processes for tests, and stop them whatever happens."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import grpc

from fedv2g.launch import ProcessGroup, free_ports

# The grid secret of the tests' grids with credentials (each EV's token is grid.world.ev_token of it).
SECRET = b"a-test-secret-of-enough-bytes"


def free_port() -> int:
    return free_ports(1)[0]


@contextlib.contextmanager
def grid_service(tmp_path: Path, *args: str, secret: bytes | None = None,
                 credentials: grpc.ChannelCredentials | None = None) -> Iterator[tuple[str, subprocess.Popen]]:
    """`fedv2g grid serve` in its own process on a free port; yields (target, process).

    `credentials`: how to reach a grid served with TLS (its readiness is checked over them).
    """
    from common.proto import grid_pb2 as pb
    from common.proto import grid_pb2_grpc as pb_grpc

    port = free_port()
    cmd = [sys.executable, "-m", "fedv2g", "grid", "serve", "--port", str(port), *args]
    if secret is not None:
        path = tmp_path / "grid.secret"
        path.write_bytes(secret)
        cmd += ["--secret-file", str(path)]
    else:
        cmd += ["--insecure"]
    group = ProcessGroup(tmp_path)
    proc = group.start(f"grid-{port}", cmd, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    target = f"127.0.0.1:{port}"
    try:
        with (grpc.insecure_channel(target) if credentials is None
              else grpc.secure_channel(target, credentials)) as channel:
            stub = pb_grpc.GridStub(channel)
            deadline = time.monotonic() + 60
            while True:
                if proc.poll() is not None:
                    raise RuntimeError(f"grid service exited: {(tmp_path / f'grid-{port}.log').read_text()}")
                try:
                    stub.Health(pb.HealthRequest(), timeout=1)
                    break
                except grpc.RpcError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)
        yield target, proc
    finally:
        group.stop()


def wait_until(condition: Callable[[], bool], what: str, timeout_s: float = 30.0, poll_s: float = 0.02) -> None:
    """Poll `condition` until it holds; AssertionError naming `what` after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting until {what}")
        time.sleep(poll_s)
