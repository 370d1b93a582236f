"""Start real service processes for tests, and stop them whatever happens."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import grpc

from fedv2g.loopback_launcher import ProcessGroup, free_ports

# The grid secret of the tests' grids with credentials (each EV's token is grid.membership.ev_token of it).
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


# ---------------------------------------------------------------------------- EV and proxy processes
TESTS = Path(__file__).resolve().parent


def _helper_cmd(call: str, *args: str) -> list[str]:
    """A command that runs `service_helpers.<call>(argv)` in a fresh interpreter."""
    return [sys.executable, "-c", f"import sys, service_helpers; service_helpers.{call}(sys.argv[1:])", *args]


def _helper_env() -> dict[str, str]:
    paths = [str(TESTS), str(TESTS.parent), os.environ.get("PYTHONPATH", "")]
    return {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": os.pathsep.join(p for p in paths if p)}


def start_ev(group: ProcessGroup, target: str, ev_id: str, *, pause_s: float = 0.0,
             read_margin_s: float | None = None, slots: int = 24) -> Path:
    """An EV process (a real RemoteGridLink) that runs episode 0 slot by slot, `pause_s` before each
    slot; returns its log, one JSON line per event (`ev_events` reads them)."""
    settings = {"target": target, "ev_id": ev_id, "pause_s": pause_s, "read_margin_s": read_margin_s,
                "slots": slots}
    group.start(f"ev-process-{ev_id}", _helper_cmd("ev_main", json.dumps(settings)), env=_helper_env())
    return group.log_dir / f"ev-process-{ev_id}.log"


def ev_main(argv: list[str]) -> None:
    """An EV's episode 0 on its link; prints {"slot", "idle", "at"} per broadcast, then {"done"} or
    {"error", "message", "at"} (times: time.monotonic, one clock for every process of the machine)."""
    import numpy as np

    from client.envs.remote_grid import READ_MARGIN_S, RemoteGridLink
    from grid.membership import ev_token

    s = json.loads(argv[0])
    margin = READ_MARGIN_S if s["read_margin_s"] is None else s["read_margin_s"]

    def say(**event: object) -> None:
        print(json.dumps({**event, "at": time.monotonic()}), flush=True)

    try:
        with RemoteGridLink(s["target"], s["ev_id"], None, ev_token(SECRET, s["ev_id"]), timeout_s=60,
                            read_margin_s=margin) as link:
            link.begin_episode(0, s["slots"])
            for t in range(s["slots"]):
                time.sleep(s["pause_s"])
                link.exchange(0, t, np.array([link.bus_ids[0]]), np.array([0.01]))
                assert link.last is not None
                say(slot=t, idle=list(link.last.idle))
        say(done=s["slots"])
    except Exception as exc:  # noqa: BLE001 - the test reads what went wrong
        say(error=type(exc).__name__, message=str(exc))


def ev_events(log: Path) -> list[dict]:
    """The JSON events an EV process printed so far (other lines, such as gRPC's, are left out)."""
    if not log.exists():
        return []
    events = []
    for line in log.read_text().splitlines():
        with contextlib.suppress(ValueError):
            event = json.loads(line)
            if isinstance(event, dict) and "at" in event:
                events.append(event)
    return events


def ev_finished(log: Path) -> bool:
    return any("done" in e or "error" in e for e in ev_events(log))


@contextlib.contextmanager
def tcp_proxy(group: ProcessGroup, target: str) -> Iterator[tuple[str, subprocess.Popen]]:
    """A plain TCP forwarder process to `target` (yields its own address and process): freezing it
    (SIGSTOP) cuts the connections through it without a FIN, as a network that drops every packet."""
    port = free_port()
    cmd = [sys.executable, "-m", "common.tcp_forward", "--port", str(port), "--target", target]
    proc = group.start(f"proxy-{port}", cmd, env=_helper_env())
    wait_until(lambda: "listening" in (group.log_dir / f"proxy-{port}.log").read_text() or proc.poll() is not None,
               "the proxy listens", timeout_s=30)
    assert proc.poll() is None, (group.log_dir / f"proxy-{port}.log").read_text()
    try:
        yield f"127.0.0.1:{port}", proc
    finally:
        proc.kill()  # a stopped process is killed too (SIGKILL needs no SIGCONT)
        proc.wait(10)


def start_learning_ev(group: ProcessGroup, target: str, k: int, run_config: str, go_file: Path, *,
                      episodes: int = 2, pause_s: float = 0.0) -> Path:
    """EV k as a ClientApp runs it (FleetEnv on a RemoteGridLink, a learning agent, run_episode) for
    episodes 0..episodes-1 of the run `run_config` (`flwr run --run-config` text), once `go_file` exists,
    `pause_s` before each slot; returns its log (`ev_events`): {"joined"}, then per episode its own
    record of each slot, then {"done"} or {"error"}."""
    settings = {"target": target, "k": k, "run_config": run_config, "go_file": str(go_file),
                "episodes": episodes, "pause_s": pause_s}
    group.start(f"learning-ev-{k}", _helper_cmd("learning_ev_main", json.dumps(settings)), env=_helper_env())
    return group.log_dir / f"learning-ev-{k}.log"


def learning_ev_main(argv: list[str]) -> None:
    """See `start_learning_ev`. Each episode's record: per slot whether the grid counted the EV, the
    power and rate the battery took, and its SoC before and after (the last pass: a batched episode
    the grid closed without the EV is stepped again at power 0)."""
    from client.envs.fleet_env import FleetEnv
    from client.envs.remote_grid import RemoteGridLink
    from client.rounds import agent_for
    from client.training import LoopConfig, run_episode
    from common import task
    from common.run_spec import RunSpec
    from grid.membership import ev_token

    s = json.loads(argv[0])
    cfg, k = RunSpec.from_text(s["run_config"]), s["k"]

    def say(**event: object) -> None:
        print(json.dumps({**event, "at": time.monotonic()}), flush=True)

    try:
        agent = agent_for(cfg, k)
        with RemoteGridLink(s["target"], f"ev-{k}", None, ev_token(SECRET, f"ev-{k}"), timeout_s=60,
                            episode_wire=cfg.episode_wire) as link:
            env = FleetEnv(cfg.world_config(), grid=link, ev_indices=[k], episode_batching=cfg.episode_batching)
            record: dict[int, dict] = {}
            step = env.step

            def recorded_step(actions):  # the EV's own record of each slot, as the env applied it
                time.sleep(s["pause_s"])
                soc = float(env._soc[0])
                out = step(actions)
                info = out[4]
                record[info["slot"]] = {"counted": bool(info["grid_counted"][0]), "power": float(info["power_mw"][0]),
                                        "rate": float(info["a_applied"][0]), "soc_before": soc,
                                        "soc": float(info["soc"][0]), "plugged": bool(info["plugged"][0])}
                if not cfg.episode_batching:
                    say(slot=info["slot"], counted=record[info["slot"]]["counted"])
                return out

            env.step = recorded_step  # type: ignore[method-assign]
            say(joined=k)
            while not Path(s["go_file"]).exists():
                time.sleep(0.05)
            loop = LoopConfig(**task.loop_settings(cfg))
            for e in range(s["episodes"]):
                record.clear()
                m = run_episode(env, agent, cfg.seed, e, grid_reward=True, learn=True, loop=loop)
                say(episode=e, sum=m.sum, slots=[record[t] for t in range(env.n_slots)])
        say(done=s["episodes"])
    except Exception as exc:  # noqa: BLE001 - the test reads what went wrong
        say(error=type(exc).__name__, message=str(exc))
