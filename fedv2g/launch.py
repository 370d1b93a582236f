"""`fedv2g launch --local`: the distributed system as real processes on this machine.

Starts the grid service, a Flower SuperLink, one SuperNode per EV and submits the run (`flwr run`
against the SuperLink), then waits for it to finish. Everything it started is stopped on exit,
on Ctrl-C and on SIGTERM. Each EV gets only its own grid credential.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from common.grpc_tuning import client_env
from common.processes import stop_tree
from common.run_config import FlowerRunConfig, check_resume
from grid.service import run_serve_command
from grid.world import ev_token

REPO = Path(__file__).resolve().parents[1]


def free_ports(n: int) -> list[int]:
    socks, ports = [], []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        ports.append(int(s.getsockname()[1]))
    for s in socks:
        s.close()
    return ports


def wait_for_port(port: int, timeout_s: float, proc: subprocess.Popen | None = None, what: str = "") -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"{what} exited with code {proc.returncode} before listening on {port}")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return
        time.sleep(0.2)
    raise TimeoutError(f"{what} did not listen on port {port} within {timeout_s} s")


@dataclass
class ProcessGroup:
    """Processes started for a run, stopped together (each in its own session, children included)."""

    log_dir: Path
    procs: list[tuple[str, subprocess.Popen]] = field(default_factory=list)
    logs: list[IO[str]] = field(default_factory=list)

    def start(self, name: str, cmd: Sequence[str], env: dict[str, str] | None = None,
              cwd: Path | None = None) -> subprocess.Popen:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        # appended: a resumed run keeps the logs of the run it continues
        log = open(self.log_dir / f"{name}.log", "a")  # noqa: SIM115 - closed by stop()
        self.logs.append(log)
        proc = subprocess.Popen(list(cmd), stdout=log, stderr=subprocess.STDOUT, env=env, cwd=cwd,
                                start_new_session=True)
        self.procs.append((name, proc))
        return proc

    def stop(self) -> None:
        """Stop every process started, and their children in sessions of their own (common.processes)."""
        stop_tree([proc.pid for _, proc in reversed(self.procs) if proc.poll() is None])
        for _, proc in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(5)
        self.procs.clear()
        for log in self.logs:
            log.close()
        self.logs.clear()


@contextlib.contextmanager
def stopped_on_exit(group: ProcessGroup) -> Iterator[ProcessGroup]:
    """Stop the group on normal exit, on exceptions, on Ctrl-C and on SIGTERM.

    SIGINT is handled here too: a process started in the background by a shell inherits SIGINT
    ignored, and Python then raises no KeyboardInterrupt for it, so a launcher started that way would
    go on running its whole run after a Ctrl-C (`kill -INT`)."""
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}

    def on_term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield group
    finally:
        group.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def resolve_prices() -> tuple[str, str]:
    """(price source, folder) as this process finds them, for every process of the run to use."""
    from common.ev_config import PriceConfig
    from common.prices import load_prices

    report = load_prices(PriceConfig()).report
    return ("synthetic", "") if report.synthetic else ("isone", str(Path(report.source).resolve()))


def flower_env(flwr_home: Path) -> dict[str, str]:
    venv_bin = str(Path(sys.executable).parent)
    return {**client_env(os.environ), "FLWR_HOME": str(flwr_home), "PATH": f"{venv_bin}:{os.environ.get('PATH', '')}",
            "FLWR_TELEMETRY_ENABLED": "0", "FLWR_DISABLE_UPDATE_CHECK": "1",
            "FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION": "1", "PYTHONPATH": str(REPO)}


def launch_local(run: FlowerRunConfig, out: Path, *, timeout_s: float = 3600.0, on_started: object = None) -> int:
    """Run the distributed training `run` on loopback; returns `flwr run`'s exit code.

    The launcher decides where the run's processes meet and write (grid address, out-dir, state-dir)
    and resolves an `auto` price source once for all of them; every other setting is `run`'s, handed
    whole to the grid service (`--run-config`, common.task) and to `flwr run`.

    `run.resume`: continue the run in `out` from its last saved round (the ServerApp's checkpoint; each
    EV's state of the round before); without it, an `out` that holds a run is refused, since its EV
    states would otherwise be taken for this run's.
    """
    out = out.resolve()
    if not run.resume and (any((out / "server").glob("global-round-*.npz")) or any((out / "ev-state").glob("ev-*"))):
        raise ValueError(f"{out} already holds a run; pass resume (fedv2g launch --resume) to continue it, "
                         "or choose another out folder")
    grid_port, link_port, *node_ports = free_ports(2 + run.num_evs)
    prices = dict(zip(("price-source", "price-dir"), resolve_prices(), strict=True)) \
        if run.price_source == "auto" and not run.price_dir else {}
    run = FlowerRunConfig.from_flower({
        **run.to_flower(), **prices, "grid-address": f"127.0.0.1:{grid_port}", "grid-spawn": False,
        "grid-secret-file": "", "out-dir": str(out / "server"), "state-dir": str(out / "ev-state")})
    if run.resume:  # before any process starts: the ServerApp would refuse it too, less visibly
        check_resume(run, out / "server")
    out.mkdir(parents=True, exist_ok=True)
    flwr_home = out / "flwr-home"
    flwr_home.mkdir(exist_ok=True)
    (flwr_home / "config.toml").write_text(
        f'[superlink]\ndefault = "fedv2g-local"\n\n[superlink.fedv2g-local]\naddress = "127.0.0.1:{link_port}"\n'
        "insecure = true\n"
    )
    secret = secrets.token_hex(32).encode()
    secret_file = out / "grid.secret"
    secret_file.write_bytes(secret)
    secret_file.chmod(0o600)
    env = flower_env(flwr_home)
    group = ProcessGroup(out / "logs")
    with stopped_on_exit(group):
        grid = group.start("grid", run_serve_command(run, secret_file=secret_file), env=env)
        link = group.start("superlink", [shutil.which("flower-superlink", path=env["PATH"]) or "flower-superlink",
                                         "--insecure", "--disable-runtime-dependency-installation",
                                         "--port", str(link_port), "--database", str(out / "superlink.db")],
                           env=env, cwd=out)
        wait_for_port(grid_port, 120, grid, "grid service")
        wait_for_port(link_port, 120, link, "flower-superlink")
        for k, port in enumerate(node_ports):
            node_config = (f'partition-id={k} num-partitions={run.num_evs} grid-address="{run.grid_address}" '
                           f'grid-token="{ev_token(secret, f"ev-{k}")}"')
            group.start(f"supernode-{k}", [shutil.which("flower-supernode", path=env["PATH"]) or "flower-supernode",
                                           "--insecure", "--superlink", f"127.0.0.1:{link_port}",
                                           "--port", str(port), "--node-config", node_config], env=env, cwd=out)
        if callable(on_started):
            on_started(group, {"grid": run.grid_address, "superlink": f"127.0.0.1:{link_port}"})
        run_config = run.to_text()
        flwr = shutil.which("flwr", path=env["PATH"]) or "flwr"
        cmd = [flwr, "run", str(REPO), "fedv2g-local", "--run-config", run_config, "--stream"]
        with (out / "logs" / "flwr-run.log").open("a") as log:
            try:
                result = subprocess.run(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, timeout=timeout_s,
                                        check=False)
            except subprocess.TimeoutExpired:
                raise TimeoutError(f"the run did not finish within {timeout_s:g} s (--timeout); every process "
                                   f"it started is stopped; logs in {out / 'logs'}") from None
        return result.returncode
