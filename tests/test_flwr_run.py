"""The README's `flwr run .` line as a new user runs it: the venv's `flwr` with nothing on PATH, a fresh
home (no ~/.flwr), Flower's own local SuperLink, which `flwr run` starts; at 2 EVs instead of 30.

- A run whose federation is too small for its `num-evs` fails at once, naming the fix.
- The README's line (its federation sized to the run) finishes with every EV replying and training,
  in a log without other libraries' request lines.
- `flwr stop` on a running run leaves no process of ours: not the grid service the ServerApp spawned,
  not a ClientApp, not Ray's (common.reaper). Flower's detached SuperLink stays, and is stopped here.
"""

from __future__ import annotations

import re
import shlex
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from service_helpers import free_port, wait_until

from common.processes import stop_tree
from common.run_config_text import run_config_text
from fedv2g.loopback_launcher import REPO

pytestmark = pytest.mark.slow

LOCAL_CONTROL_PORT = 39093  # Flower 1.42's local SuperLink (flwr.cli.constant.LOCAL_CONTROL_API_ADDRESS)
EVS = 2


def readme_line() -> list[str]:
    """The README's Simulation Engine command, as words."""
    text = (REPO / "README.md").read_text()
    line = next(m.group(1) for m in re.finditer(r"^(\.venv/bin/flwr run \..*?)(?:\s+#.*)?$", text, re.M))
    return shlex.split(line)


def sized(words: list[str], evs: int) -> list[str]:
    """The README's command with its federation of `evs` SuperNodes instead of 30."""
    return [re.sub(r"\b30\b", str(evs), w) if w.startswith("num-supernodes") else w for w in words]


def local_superlink_up() -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", LOCAL_CONTROL_PORT)) == 0


def ours(home: Path) -> dict[int, str]:
    """pid -> command line of every live process started under `home` (its environment's HOME)."""
    found: dict[int, str] = {}
    for proc in Path("/proc").iterdir():
        try:
            env = (proc / "environ").read_bytes().split(b"\0")
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        if f"HOME={home}".encode() in env and cmd:
            found[int(proc.name)] = cmd
    return found


def flwr_of_superlink(cmd: str) -> bool:
    """Flower's local SuperLink and the SuperExec it keeps: these may stay after a run."""
    return "flower-superlink" in cmd or "flower-superexec" in cmd


@pytest.fixture
def fresh_home(tmp_path):
    if local_superlink_up():
        pytest.skip(f"a local Flower SuperLink already answers on port {LOCAL_CONTROL_PORT}: this test needs "
                    "the one a fresh home starts")
    home = tmp_path / "home"
    home.mkdir()
    env = {"HOME": str(home), "PATH": "/usr/bin:/bin", "LANG": "C.UTF-8", "FLWR_TELEMETRY_ENABLED": "0",
           "FLWR_DISABLE_UPDATE_CHECK": "1"}
    try:
        yield home, env
    finally:
        stop_tree(list(ours(home)))  # Flower's local SuperLink, and anything a failed check left


def flwr(env: dict[str, str], *words: str, timeout_s: float = 600) -> subprocess.CompletedProcess:
    venv_flwr = str(Path(sys.executable).parent / "flwr")
    return subprocess.run([venv_flwr, *words], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout_s)


def small_run(tmp_path: Path, name: str, **keys: object) -> str:
    return run_config_text({"num-evs": EVS, "grid-address": f"127.0.0.1:{free_port()}",
                            "out-dir": str(tmp_path / name / "server"), "state-dir": str(tmp_path / name / "ev"),
                            **keys})


def test_the_readme_flwr_run_trains_every_ev_and_flwr_stop_leaves_nothing(tmp_path, fresh_home):
    home, env = fresh_home
    words = readme_line()
    assert words[:3] == [".venv/bin/flwr", "run", "."] and {"--federation-config", "--stream"} <= set(words), words

    # 1. The default local federation (2 SuperNodes) for a run of 3 EVs: refused at once.
    t0 = time.monotonic()
    refused = flwr(env, "run", ".", "--stream", "--run-config", small_run(tmp_path, "small", **{"num-evs": 3}))
    out = refused.stdout + refused.stderr
    assert "FederationTooSmallError" in out and 'num-supernodes=3' in out, out[-3000:]
    assert time.monotonic() - t0 < 120, time.monotonic() - t0

    # 2. The README's line, its federation sized to the run: every EV replies, and trains.
    run = flwr(env, *sized(words, EVS)[1:], "--run-config",
               small_run(tmp_path, "a", **{"num-server-rounds": 2, "episodes-per-round": 3, "learning-starts": 48,
                                            "batch-size": 32, "gradient-steps": 2}))
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[-3000:]
    assert f"round 1: {EVS}/{EVS} EVs replied" in out, out[-3000:]
    updates = re.search(r"round 1: .* gradient updates per EV (\d+) to (\d+)", out)
    assert updates and int(updates.group(1)) > 0, out[-3000:]  # every EV took gradient steps
    assert "httpx" not in out and "HTTP Request" not in out, [ln for ln in out.splitlines() if "HTTP" in ln][:3]
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    board = EventAccumulator(str(tmp_path / "a" / "server" / "tensorboard"))
    board.Reload()
    assert [e.value for e in board.Scalars("round/replies")] == [EVS, EVS], board.Tags()  # the ServerApp's dashboard

    # 3. A second run, stopped while its EVs train: nothing of ours stays.
    started = flwr(env, *[w for w in sized(words, EVS)[1:] if w != "--stream"], "--run-config",
                   small_run(tmp_path, "b", **{"num-server-rounds": 1000}))
    run_id = re.search(r"Successfully started run (\d+)", started.stdout)
    assert run_id, started.stdout + started.stderr
    grid_log = tmp_path / "b" / "server" / "grid.log"
    wait_until(lambda: grid_log.exists() and "episode 1:" in grid_log.read_text(), "the run's EVs train",
               timeout_s=300, poll_s=1)
    running = " | ".join(ours(home).values())
    assert "grid serve" in running and "ClientAppActor" in running, running
    stopped = flwr(env, "stop", run_id.group(1))
    assert stopped.returncode == 0, stopped.stdout + stopped.stderr
    wait_until(lambda: all(flwr_of_superlink(c) for c in ours(home).values()), "nothing of the run is left",
               timeout_s=60, poll_s=1)
