"""Start real service processes for tests, and stop them whatever happens."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import grpc


def free_port() -> int:
    from fedv2g.launch import free_ports

    return free_ports(1)[0]


@contextlib.contextmanager
def grid_service(tmp_path: Path, *args: str, secret: bytes | None = None) -> Iterator[tuple[str, subprocess.Popen]]:
    """`fedv2g grid serve` in its own process on a free port; yields (target, process)."""
    from common.proto import grid_pb2 as pb
    from common.proto import grid_pb2_grpc as pb_grpc

    port = free_port()
    cmd = [sys.executable, "-m", "fedv2g", "grid", "serve", "--port", str(port), *args]
    if secret is not None:
        path = tmp_path / "grid.secret"
        path.write_bytes(secret)
        cmd += ["--secret-file", str(path)]
    log = open(tmp_path / f"grid-{port}.log", "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    target = f"127.0.0.1:{port}"
    try:
        with grpc.insecure_channel(target) as channel:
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
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
        log.close()
