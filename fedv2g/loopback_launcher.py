"""`fedv2g launch` (or `fedv2g launch --local`): the distributed system as real processes on one host.

Starts the grid service, a Flower SuperLink, one SuperNode per EV and submits the run (`flwr run`
against the SuperLink), then waits for it to finish. Everything it started is stopped on exit,
on Ctrl-C and on SIGTERM, the processes of Flower's own that outlived their parent included. Each EV
gets only its own grid credential.

While it waits, it watches the processes the run cannot go on without: the SuperLink (its death is
an error naming it) and the ServerApp the SuperLink starts. The grid service it restarts when it
dies (common.processes.Restarting, as a resumed run's grid; its EVs replay their round,
client.rounds), and names it in an error only when it is left down after 5 restarts. A killed
ServerApp ends neither `flwr run` nor the run in the SuperLink until the SuperLink misses its
heartbeats, about a minute later, and `flwr run` then exits 0; so the launcher asks the SuperLink for
the run's status (`flwr ls`) when the ServerApp process is gone, and once more when `flwr run` ends,
and a run not `finished:completed` is an error. A SuperNode that dies before it listens (its port
taken) is an error naming it, as the ServerApp would otherwise wait `nodes-timeout-s` for it; one that
dies later is no error: the ServerApp goes on without its EV (server.server_app).
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import re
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
from common.processes import Restarting, ended, process_tree, start_time, stop_tree
from common.run_spec import RunSpec
from common.saved_run_config import check_resume
from fedv2g.app_bundle import APP_FOLDER, stage_app
from grid.membership import ev_token
from grid.spawn import kept_grid

REPO = Path(__file__).resolve().parents[1]


# Where the launcher's listening ports come from: below the kernel's ephemeral range, which the source ports of
# outgoing connections are taken from. A port bound and released to be handed to a process (port 0's way) is
# free again until that process binds it, and meanwhile any connection on the machine (a gRPC channel of a run
# beside this one) can be given it as its source port; a SuperNode then dies at start, "address already in use".
# Below that range only a process that names a port can take it.
LISTEN_PORTS_FROM = 20000


def ephemeral_ports() -> tuple[int, int]:
    """The kernel's range of source ports for outgoing connections (Linux's default where it is not readable)."""
    try:
        low, high = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(low), int(high)
    except (OSError, ValueError):
        return 32768, 60999


def free_ports(n: int) -> list[int]:
    """`n` distinct ports free on 127.0.0.1 now, drawn at random below the ephemeral range (LISTEN_PORTS_FROM)."""
    low = ephemeral_ports()[0]
    pool = range(LISTEN_PORTS_FROM, low) if low - LISTEN_PORTS_FROM >= 1000 else range(1024, low)
    draw = random.SystemRandom()
    ports: list[int] = []
    for _ in range(50 * n):
        if len(ports) == n:
            break
        port = draw.choice(pool)
        if port in ports:
            continue
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
        ports.append(port)
    if len(ports) == n:
        return ports
    raise RuntimeError(f"found {len(ports)} free ports of {n} in {pool.start}..{pool.stop - 1} on 127.0.0.1")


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
    # pid -> (start time, command line) of every descendant `record_tree` saw: one whose parent died is
    # re-parented, and stop() could not find it from the processes started
    seen: dict[int, tuple[str, str]] = field(default_factory=dict)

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

    def proc(self, name: str) -> subprocess.Popen:
        return dict(self.procs)[name]

    def record_tree(self) -> None:
        """Remember the started processes' descendants now alive, with their command lines (read again
        each time: a process seen between its fork and its exec still shows its parent's)."""
        live = [proc.pid for _, proc in self.procs if proc.poll() is None]  # a reaped one's pid may be reused
        for pid, started in process_tree(live).items():
            before = self.seen.get(pid, ("", ""))
            self.seen[pid] = (started, command_line(pid) or (before[1] if before[0] == started else ""))

    def gone(self, marker: str) -> list[int]:
        """Recorded descendants whose command line holds `marker` and that have ended since."""
        return [pid for pid, (started, cmd) in self.seen.items() if marker in cmd and start_time(pid) != started]

    def stop(self) -> None:
        """Stop every process started, and their children in sessions of their own (common.processes),
        and every recorded descendant still alive."""
        live = [proc.pid for _, proc in reversed(self.procs) if proc.poll() is None]
        stop_tree(live, descendants=[pid for pid, (started, _) in self.seen.items()
                                     if pid not in live and start_time(pid) == started])
        for _, proc in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(5)
        self.procs.clear()
        for log in self.logs:
            log.close()
        self.logs.clear()


def command_line(pid: int) -> str:
    """A process's command line, its arguments joined by spaces ('' for a gone process)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


# The process the run cannot go on without: its death ends the launch. (The grid service, which the
# run can lose, is started again: common.processes.Restarting; its EVs replay their round.)
ESSENTIAL = {"superlink": "flower-superlink"}
SERVERAPP = "flwr-serverapp"  # the ServerApp's process, the SuperLink's (via its SuperExec)
COMPLETED = "finished:completed"


def run_status(env: dict[str, str], run_id: str) -> str:
    """Run `run_id`'s status as the SuperLink reports it (`flwr ls`): 'finished:completed', or e.g.
    'finished:failed (No heartbeat received from the task)', with its details when it has any."""
    flwr = shutil.which("flwr", path=env["PATH"]) or "flwr"
    done = subprocess.run([flwr, "ls", "fedv2g-local", "--run-id", run_id, "--format", "json"], env=env,
                          capture_output=True, text=True, timeout=120, check=False)
    try:
        run = json.loads(done.stdout)["runs"][0]
    except (ValueError, KeyError, IndexError):
        return f"unknown (flwr ls exited with code {done.returncode}: {(done.stdout + done.stderr)[-300:]})"
    details = str(run.get("status-details") or "")
    return f"{run['status']} ({details})" if details and details != "N/A" else str(run["status"])


def wait_for_run(group: ProcessGroup, flwr_run: subprocess.Popen, env: dict[str, str], log: Path, log_from: int,
                 timeout_s: float, grid: Restarting) -> int:
    """Wait for `flwr run` (its output goes to `log`, this launch's from byte `log_from`); returns its
    exit code. RuntimeError naming the process when an essential one or the ServerApp ends first, when
    the grid service is left down after its restarts, or when the run ends other than
    `finished:completed`; TimeoutError after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    checked: set[int] = set()

    def status() -> str:
        found = re.search(r"Successfully started run (\d+)", log.read_bytes()[log_from:].decode(errors="replace"))
        return run_status(env, found.group(1)) if found else "unknown (no run id in flwr run's output)"

    while True:
        group.record_tree()
        for name, what in ESSENTIAL.items():
            proc = group.proc(name)
            if proc.poll() is not None:
                raise RuntimeError(f"{what} {ended(proc.returncode)} (pid {proc.pid}) during the run")
        if grid.given_up:
            raise RuntimeError(f"the grid service {ended(grid.proc.returncode)} (pid {grid.proc.pid}) after "
                               f"{grid.restarts} restarts during the run")
        code = flwr_run.poll()
        if code is not None:
            final = status() if code == 0 else ""
            if code == 0 and final != COMPLETED:
                raise RuntimeError(f"flwr run exited 0 but the SuperLink has the run {final}")
            return code
        for pid in set(group.gone(SERVERAPP)) - checked:
            checked.add(pid)  # it pushes its final status before it exits: a run still going lost it
            now = status()
            if now != COMPLETED:
                raise RuntimeError(f"the ServerApp ({SERVERAPP}, pid {pid}) ended but the SuperLink has the run {now}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"the run did not finish within {timeout_s:g} s (--timeout)")
        time.sleep(0.5)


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
    from common.ev_world.config import PriceConfig
    from common.ev_world.prices import load_prices

    report = load_prices(PriceConfig()).report
    return ("synthetic", "") if report.synthetic else ("isone", str(Path(report.source).resolve()))


def flower_env(flwr_home: Path) -> dict[str, str]:
    venv_bin = str(Path(sys.executable).parent)
    return {**client_env(os.environ), "FLWR_HOME": str(flwr_home), "PATH": f"{venv_bin}:{os.environ.get('PATH', '')}",
            "FLWR_TELEMETRY_ENABLED": "0", "FLWR_DISABLE_UPDATE_CHECK": "1",
            "FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION": "1", "PYTHONPATH": str(REPO)}


def launch_local(run: RunSpec, out: Path, *, timeout_s: float = 3600.0, on_started: object = None,
                 forward_evs: Sequence[int] = ()) -> int:
    """Run the distributed training `run` on loopback; returns `flwr run`'s exit code.

    The launcher decides where the run's processes meet and write (grid address, out-dir, state-dir)
    and resolves an `auto` price source once for all of them; every other setting is `run`'s, handed
    whole to the grid service (`--run-config`, common.task) and to `flwr run`.

    `forward_evs`: EVs that reach the grid through a TCP forwarder of their own (`common.tcp_forward`, the
    group's `forward-ev-K` process), where a network fault can be injected (bench.chaos freezes one).

    `run.resume`: continue the run in `out` from its last saved round (the ServerApp's checkpoint; each
    EV's state of the round before); without it, an `out` that holds a run is refused, since its EV
    states would otherwise be taken for this run's.
    """
    out = out.resolve()
    if not run.resume and (any((out / "server").glob("global-round-*.npz")) or any((out / "ev-state").glob("ev-*"))):
        raise ValueError(f"{out} already holds a run; pass resume (fedv2g launch --resume) to continue it, "
                         "or choose another out folder")
    if bad := [k for k in forward_evs if not 0 <= k < run.num_evs]:
        raise ValueError(f"forward EV {bad[0]}: the run has EVs 0-{run.num_evs - 1}")
    grid_port, link_port, *node_ports = free_ports(2 + run.num_evs)
    forward_ports = dict(zip(sorted(set(forward_evs)), free_ports(len(set(forward_evs))), strict=True))
    prices = dict(zip(("price-source", "price-dir"), resolve_prices(), strict=True)) \
        if run.price_source == "auto" and not run.price_dir else {}
    run = RunSpec.from_flower({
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
    (out / "logs").mkdir(parents=True, exist_ok=True)
    with stopped_on_exit(group), (out / "logs" / "grid.log").open("a") as grid_log, \
            kept_grid(run, grid_log, secret_file=secret_file, env=env) as grid:
        link = group.start("superlink", [shutil.which("flower-superlink", path=env["PATH"]) or "flower-superlink",
                                         "--insecure", "--disable-runtime-dependency-installation",
                                         "--port", str(link_port), "--database", str(out / "superlink.db")],
                           env=env, cwd=out)
        wait_for_port(grid_port, 120, grid.proc, "grid service")
        wait_for_port(link_port, 120, link, "flower-superlink")
        for k, port in forward_ports.items():
            forwarder = group.start(f"forward-ev-{k}", [sys.executable, "-m", "common.tcp_forward", "--port",
                                                        str(port), "--target", run.grid_address], env=env, cwd=REPO)
            wait_for_port(port, 60, forwarder, f"EV {k}'s forwarder")
        for k, port in enumerate(node_ports):
            address = f"127.0.0.1:{forward_ports[k]}" if k in forward_ports else run.grid_address
            node_config = (f'partition-id={k} num-partitions={run.num_evs} grid-address="{address}" '
                           f'grid-token="{ev_token(secret, f"ev-{k}")}"')
            group.start(f"supernode-{k}", [shutil.which("flower-supernode", path=env["PATH"]) or "flower-supernode",
                                           "--insecure", "--superlink", f"127.0.0.1:{link_port}",
                                           "--port", str(port), "--node-config", node_config], env=env, cwd=out)
        if callable(on_started):
            on_started(group, {"grid": run.grid_address, "superlink": f"127.0.0.1:{link_port}"})
        flwr = shutil.which("flwr", path=env["PATH"]) or "flwr"
        log = out / "logs" / "flwr-run.log"
        log_from = log.stat().st_size if log.exists() else 0
        app = stage_app(REPO, out / APP_FOLDER)  # what Flower bundles, without its walk of the whole checkout
        flwr_run = group.start("flwr-run", [flwr, "run", str(app), "fedv2g-local", "--run-config", run.to_text(),
                                            "--stream"], env=env)
        try:
            # Each SuperNode listens before it connects to the SuperLink: one that died at start (its port taken)
            # would leave the ServerApp waiting `nodes-timeout-s` for a fleet that never completes.
            for k, port in enumerate(node_ports):
                wait_for_port(port, 120, group.proc(f"supernode-{k}"), f"supernode-{k} (flower-supernode)")
            return wait_for_run(group, flwr_run, env, log, log_from, timeout_s, grid)
        except (RuntimeError, TimeoutError) as exc:
            raise type(exc)(f"{exc}; every process it started is stopped; logs in {out / 'logs'}") from None
