"""The distributed system as real processes on loopback: grid service, SuperLink, 3 SuperNodes, ServerApp.

One run of 2 rounds x 3 episodes; during round 1, once every EV is in it, one EV's ClientApp process
is killed. The run must complete, the rounds must change the global model, and the episode in
progress and the round's later episodes must go on without it, waiting no deadline for it.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import grpc
import numpy as np
import pytest

from common.processes import processes_of_folder
from common.proto import grid_pb2 as pb
from common.proto import grid_pb2_grpc as pb_grpc
from common.run_spec import RunSpec
from fedv2g.loopback_launcher import launch_local

pytestmark = pytest.mark.slow  # real processes or whole runs: outside the fast lane


def _group_processes(pgid: int) -> list[tuple[int, str]]:
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if os.getpgid(int(entry.name)) != pgid:
                continue
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ProcessLookupError):
            continue
        out.append((int(entry.name), cmd))
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("launch")
    killed: dict[str, object] = {}

    def killer(group, addresses):
        supernode = dict(group.procs)["supernode-2"]
        stub = pb_grpc.GridStub(grpc.insecure_channel(addresses["grid"]))

        def watch():
            deadline = time.monotonic() + 400
            while time.monotonic() < deadline:
                try:
                    health = stub.Health(pb.HealthRequest(), timeout=2)
                except grpc.RpcError:
                    time.sleep(0.5)
                    continue
                # Round 1 runs episodes 3, 4 and 5: kill EV 2's ClientApp once it is in the round (the
                # round's first slot closed: every EV had connected) and before its last slot.
                if (health.episode == 3 and health.slot >= 1) or health.episode == 4 or (
                        health.episode == 5 and health.slot < 23):
                    for pid, cmd in _group_processes(supernode.pid):
                        if "clientapp" in cmd and pid != supernode.pid:
                            os.kill(pid, signal.SIGKILL)
                            killed.update(pid=pid, episode=health.episode, slot=health.slot, cmd=cmd)
                    if killed:
                        # where the grid stood once the EV was dead: on a loaded machine the fleet may
                        # close slots between the query above and the kill, and the EV count in them
                        for _ in range(20):
                            try:
                                after = stub.Health(pb.HealthRequest(), timeout=2)
                            except grpc.RpcError:
                                time.sleep(0.2)
                                continue
                            killed.update(episode_after=after.episode, slot_after=after.slot)
                            break
                        return
                time.sleep(0.01)

        threading.Thread(target=watch, daemon=True).start()

    t0 = time.monotonic()
    run = RunSpec(num_evs=3, num_server_rounds=2, episodes_per_round=3, gradient_steps=2, learning_starts=24,
                  batch_size=16, slot_deadline_s=2.0, first_slot_deadline_s=150.0)
    rc = launch_local(run, out, timeout_s=600, on_started=killer)
    return {"rc": rc, "out": out, "killed": killed, "seconds": time.monotonic() - t0}


def test_run_completes_and_changes_the_global_model(run):
    out = run["out"]
    assert run["rc"] == 0, (out / "logs" / "flwr-run.log").read_text()[-3000:]
    r0 = np.load(out / "server" / "global-round-000.npz")
    r1 = np.load(out / "server" / "global-round-001.npz")
    from client.rounds import agent_for

    init = agent_for(RunSpec(num_evs=3, batch_size=16), 0).federated_arrays()
    assert set(r0.files) == set(init) and r0.files
    assert any(not np.array_equal(init[k], r0[k]) for k in init), "round 0 did not change the global model"
    assert any(not np.array_equal(r0[k], r1[k]) for k in r0.files), "round 1 did not change the global model"
    assert processes_of_folder(out.resolve()) == [], "processes of the run left running after it ended"


def test_killed_ev_does_not_stall_the_round_or_the_episode(run):
    out = run["out"]
    assert run["killed"], "the test did not find EV 2's ClientApp process to kill"
    grid_log = (out / "logs" / "grid.log").read_text()
    # Round 1's episodes (3, 4, 5) all finished; EV 2 was counted idle for the rest of the one it died
    # in and in every later one, and none of them waited a deadline for it.
    lines = {int(line.split("episode ")[1].split(":")[0]): line for line in grid_log.splitlines()
             if "fedv2g.grid episode " in line}
    assert set(range(6)) <= set(lines), grid_log[-2000:]

    def idle(episode: int) -> int:
        return int(lines[episode].split(" s, ")[1].split(" idle")[0])

    def seconds(episode: int) -> float:
        return float(lines[episode].split(" slots in ")[1].split(" s,")[0])

    episode = int(run["killed"]["episode"])
    if run["killed"].get("episode_after") == episode:  # counted at most up to the slot open after its death
        assert idle(episode) >= 24 - int(run["killed"]["slot_after"]) - 1, lines[episode]
    for later in range(episode + 1, 6):
        assert idle(later) == 24, lines[later]  # and absent from the round's later episodes
    for e in range(episode, 6):
        assert seconds(e) < 10.0, lines[e]  # at most one slot deadline (2 s) spent on it, never a stall
    server_log = (out / "logs" / "flwr-run.log").read_text()
    assert "round 1: 2/3 EVs replied" in server_log
    assert run["seconds"] < 400


def test_episode_wire_slots_needs_episode_batching() -> None:

    assert RunSpec.from_flower({"episode-batching": True, "episode-wire": "slots"}).episode_wire == "slots"
    with pytest.raises(ValueError, match="episode-wire 'slots'.*episode-batching"):
        RunSpec.from_flower({"episode-wire": "slots"})
    with pytest.raises(ValueError, match="episode-wire"):
        RunSpec.from_flower({"episode-batching": True, "episode-wire": "bulk"})


def test_local_is_the_default_and_the_flag_changes_nothing() -> None:
    from fedv2g.cli import build_parser

    plain, flagged = (vars(build_parser().parse_args(["launch", *flag, "--num-evs", "2"]))
                      for flag in ([], ["--local"]))
    assert plain.pop("local") is False and flagged.pop("local") is True
    assert plain == flagged


def test_launch_checks_the_run_config_before_starting_anything(tmp_path) -> None:
    import subprocess
    import sys

    out = tmp_path / "never"
    for args, reason in [(["--episode-wire", "slots"], "episode-wire 'slots'"),
                         (["--run-config", "batch-size=0"], "batch-size"),
                         (["--num-evs", "2", "--run-config", "num-evs=4"], "num-evs: given in --run-config and as")]:
        # with and without --local (accepted, the only mode)
        local = ["--local"] if "--num-evs" in args else []
        cli = subprocess.run([sys.executable, "-m", "fedv2g", "launch", *local, "--out", str(out), *args],
                             capture_output=True, text=True, timeout=120, check=False)
        assert cli.returncode == 2 and reason in cli.stderr and "Traceback" not in cli.stderr, cli.stderr
    assert not out.exists()


def test_ctrl_c_stops_every_process_the_launch_started(tmp_path) -> None:
    import subprocess
    import sys

    out = (tmp_path / "interrupted").resolve()
    env = {**os.environ, "FLWR_TELEMETRY_ENABLED": "0", "FLWR_DISABLE_UPDATE_CHECK": "1"}
    # 500 episodes: the run cannot end by itself before the Ctrl-C, however slow the machine is
    # Started with SIGINT ignored, as a shell starts a background job (and CI may run the suite so):
    # the launcher must still stop on it.
    proc = subprocess.Popen([sys.executable, "-m", "fedv2g", "launch", "--local", "--num-evs", "2",
                             "--num-server-rounds", "1", "--episodes-per-round", "500", "--out", str(out)],
                            env=env, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        deadline = time.monotonic() + 120
        # the run is submitted (the launcher opens flwr-run.log as it starts `flwr run`, after every
        # SuperNode) and the grid, SuperLink and SuperNodes are running
        while not ((out / "logs" / "flwr-run.log").exists() and len(processes_of_folder(out)) >= 4):
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.stderr else ""
            time.sleep(0.2)
        started = processes_of_folder(out)
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(120)
    finally:
        if proc.poll() is None:
            proc.kill()
    stderr = proc.stderr.read() if proc.stderr else ""
    assert rc == 130, stderr
    assert "interrupted; every process it started is stopped" in stderr
    deadline = time.monotonic() + 10  # processes killed by the launcher may take a moment to be reaped
    while processes_of_folder(out) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert processes_of_folder(out) == [], f"left running after Ctrl-C (of {len(started)} started)"


def test_evaluate_reads_the_distributed_runs_global_model(run, tmp_path) -> None:
    import json
    import shutil
    import subprocess
    import sys

    model = run["out"] / "server" / "global-round-001.npz"
    cmd = [sys.executable, "-m", "fedv2g", "evaluate", "--days", "2", "--no-baselines", "--json",
           "--out", str(tmp_path / "eval")]
    done = subprocess.run([*cmd, "--checkpoint", str(model)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])["fedsac"]
    assert report["days"] == 2 and np.isfinite(report["sum"]) and report["sigma_g_mw"] > 0
    assert (tmp_path / "eval" / "table.md").exists()
    # without the run config beside it, the fleet it was trained for is unknown: a clear error
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(model, alone / model.name)
    done = subprocess.run([*cmd, "--checkpoint", str(alone / model.name)], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 2 and "no run-config.json beside it" in done.stderr, done.stderr


def test_listening_ports_are_drawn_below_the_ephemeral_range_and_free() -> None:
    """An outgoing connection's source port comes from the ephemeral range: a port handed to a process from
    there can be taken before the process binds it."""
    import socket

    from fedv2g.loopback_launcher import LISTEN_PORTS_FROM, ephemeral_ports, free_ports

    ports = free_ports(40)
    assert len(set(ports)) == 40 and all(LISTEN_PORTS_FROM <= p < ephemeral_ports()[0] for p in ports)
    for port in ports:
        with socket.socket() as s:
            s.bind(("127.0.0.1", port))


def test_a_supernode_that_cannot_listen_ends_the_launch_at_once_naming_it(tmp_path, monkeypatch) -> None:
    """A SuperNode whose port another process holds dies at start: the launch ends with its name instead of
    the ServerApp waiting `nodes-timeout-s` for it, and leaves nothing running."""
    import socket

    import fedv2g.loopback_launcher as launcher

    holder = socket.socket()  # bound, not listening: as an outgoing connection's source port holds it
    holder.bind(("127.0.0.1", 0))
    taken = holder.getsockname()[1]
    drawn = launcher.free_ports

    def with_a_taken_port(n: int) -> list[int]:  # the grid's, the SuperLink's, then the SuperNodes' ports
        ports = drawn(n)
        return ports[:2] + [taken] + ports[3:] if n > 2 else ports

    monkeypatch.setattr(launcher, "free_ports", with_a_taken_port)
    out = tmp_path / "run"
    started = time.monotonic()
    try:
        with pytest.raises(RuntimeError, match=r"supernode-0 \(flower-supernode\) exited with code 1 before "
                                               rf"listening on {taken}.*every process it started is stopped"):
            launch_local(RunSpec.from_flower({"num-evs": 2, "num-server-rounds": 1, "episodes-per-round": 1}), out)
    finally:
        holder.close()
    assert time.monotonic() - started < 120
    assert processes_of_folder(out) == []
    assert "address already in use" in (out / "logs" / "supernode-0.log").read_text()
