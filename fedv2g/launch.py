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
from fedv2g.processes import stop_tree
from grid.service import serve_command
from grid.world import GridServiceConfig, ev_token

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
        """Stop every process started, and their children in sessions of their own (fedv2g.processes)."""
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
    """Stop the group on normal exit, on exceptions, on Ctrl-C and on SIGTERM."""
    previous = signal.getsignal(signal.SIGTERM)

    def on_term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    try:
        yield group
    finally:
        group.stop()
        signal.signal(signal.SIGTERM, previous)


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


def run_config_arg(values: dict[str, object]) -> str:
    def toml(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace('"', '\\"') + '"'
        return repr(v)

    return " ".join(f"{k}={toml(v)}" for k, v in values.items())


def launch_local(evs: int, rounds: int, episodes: int, out: Path, *, seed: int = 0, algo: str = "fedsac",
                 gradient_steps: int = 6, learning_starts: int = 512, batch_size: int = 512,
                 slot_deadline_s: float = 5.0, first_slot_deadline_s: float = 180.0,
                 timeout_s: float = 3600.0, on_started: object = None, episode_batching: bool = False,
                 episode_wire: str = "batch", resume: bool = False) -> int:
    """Run a distributed training on loopback; returns `flwr run`'s exit code.

    `resume`: continue the run in `out` from its last saved round (the ServerApp's checkpoint; each
    EV's state of the round before); without it, an `out` that holds a run is refused, since its
    EV states would otherwise be taken for this run's.

    The run config is checked (FlowerRunConfig, as the ServerApp and ClientApps read it) before any
    process starts, so a bad value is a ValueError naming it, not a failed run.
    """
    from common.run_config import FlowerRunConfig, check_resume

    settings: dict[str, object] = {
        "num-server-rounds": rounds, "episodes-per-round": episodes, "algo": algo, "seed": seed,
        "gradient-steps": gradient_steps, "learning-starts": learning_starts, "batch-size": batch_size,
        "num-evs": evs, "slot-deadline-s": slot_deadline_s, "first-slot-deadline-s": first_slot_deadline_s,
        "episode-batching": episode_batching, "episode-wire": episode_wire, "resume": resume,
    }
    FlowerRunConfig.from_flower(settings)
    out = out.resolve()
    if not resume and (any((out / "server").glob("global-round-*.npz")) or any((out / "ev-state").glob("ev-*"))):
        raise ValueError(f"{out} already holds a run; pass resume (fedv2g launch --resume) to continue it, "
                         "or choose another out folder")
    out.mkdir(parents=True, exist_ok=True)
    grid_port, link_port, *node_ports = free_ports(2 + evs)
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
    price_source, price_dir = resolve_prices()
    if resume:  # before any process starts: the ServerApp would refuse it too, less visibly
        check_resume(FlowerRunConfig.from_flower({**settings, "price-source": price_source}), out / "server")
    group = ProcessGroup(out / "logs")
    with stopped_on_exit(group):
        grid_cfg = GridServiceConfig(n_evs=evs, world_seed=seed, slot_deadline_s=slot_deadline_s,
                                     first_slot_deadline_s=first_slot_deadline_s)
        grid = group.start("grid", serve_command(grid_cfg, port=grid_port, secret_file=secret_file,
                                                 price_source=price_source, price_dir=price_dir or None), env=env)
        link = group.start("superlink", [shutil.which("flower-superlink", path=env["PATH"]) or "flower-superlink",
                                         "--insecure", "--disable-runtime-dependency-installation",
                                         "--port", str(link_port), "--database", str(out / "superlink.db")],
                           env=env, cwd=out)
        wait_for_port(grid_port, 120, grid, "grid service")
        wait_for_port(link_port, 120, link, "flower-superlink")
        for k, port in enumerate(node_ports):
            node_config = (f'partition-id={k} num-partitions={evs} grid-address="127.0.0.1:{grid_port}" '
                           f'grid-token="{ev_token(secret, f"ev-{k}")}"')
            group.start(f"supernode-{k}", [shutil.which("flower-supernode", path=env["PATH"]) or "flower-supernode",
                                           "--insecure", "--superlink", f"127.0.0.1:{link_port}",
                                           "--port", str(port), "--node-config", node_config], env=env, cwd=out)
        if callable(on_started):
            on_started(group, {"grid": f"127.0.0.1:{grid_port}", "superlink": f"127.0.0.1:{link_port}"})
        run_config = run_config_arg({
            **settings, "grid-address": f"127.0.0.1:{grid_port}", "grid-spawn": False,
            "out-dir": str(out / "server"), "state-dir": str(out / "ev-state"),
            "price-source": price_source, "price-dir": price_dir,
        })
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
