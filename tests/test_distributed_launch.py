"""The distributed system as real processes on loopback: grid service, SuperLink, 3 SuperNodes, ServerApp.

One run of 2 rounds x 2 episodes; during round 1 one EV's ClientApp process is killed. The run must
complete, the rounds must change the global model, and the episode in progress must go on without it.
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

from common.proto import grid_pb2 as pb
from common.proto import grid_pb2_grpc as pb_grpc
from fedv2g.launch import launch_local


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
                # Round 1 runs episodes 2 and 3: kill EV 2's ClientApp as soon as one of them is under way.
                if health.episode in (2, 3) and 0 <= health.slot < 23:
                    for pid, cmd in _group_processes(supernode.pid):
                        if "clientapp" in cmd and pid != supernode.pid:
                            os.kill(pid, signal.SIGKILL)
                            killed.update(pid=pid, episode=health.episode, slot=health.slot, cmd=cmd)
                    if killed:
                        return
                time.sleep(0.05)

        threading.Thread(target=watch, daemon=True).start()

    t0 = time.monotonic()
    rc = launch_local(3, 2, 2, out, gradient_steps=2, learning_starts=24, batch_size=16,
                      slot_deadline_s=2.0, first_slot_deadline_s=150.0, timeout_s=600, on_started=killer)
    return {"rc": rc, "out": out, "killed": killed, "seconds": time.monotonic() - t0}


def test_run_completes_and_changes_the_global_model(run):
    out = run["out"]
    assert run["rc"] == 0, (out / "logs" / "flwr-run.log").read_text()[-3000:]
    r0 = np.load(out / "server" / "global-round-000.npz")
    r1 = np.load(out / "server" / "global-round-001.npz")
    from client.client_app import agent_for
    from common.run_config import FlowerRunConfig

    init = agent_for(FlowerRunConfig(num_evs=3, batch_size=16), 0).federated_arrays()
    assert set(r0.files) == set(init) and r0.files
    assert any(not np.array_equal(init[k], r0[k]) for k in init), "round 0 did not change the global model"
    assert any(not np.array_equal(r0[k], r1[k]) for k in r0.files), "round 1 did not change the global model"


def test_killed_ev_does_not_stall_the_round_or_the_episode(run):
    out = run["out"]
    assert run["killed"], "the test did not find EV 2's ClientApp process to kill"
    grid_log = (out / "logs" / "grid.log").read_text()
    # Episodes 2 and 3 (round 1) both finished; EV 2 was counted idle in the rest of episode 2.
    lines = {int(line.split("episode ")[1].split(":")[0]): line for line in grid_log.splitlines()
             if "fedv2g.grid episode " in line}
    assert {0, 1, 2, 3} <= set(lines), grid_log[-2000:]

    def idle(episode: int) -> int:
        return int(lines[episode].split(" s, ")[1].split(" idle")[0])

    episode, slot = int(run["killed"]["episode"]), int(run["killed"]["slot"])
    assert idle(episode) >= 24 - slot - 1  # counted idle for the rest of the episode it died in
    if episode == 2:
        assert idle(3) == 24  # and not waited for in the next one
    server_log = (out / "logs" / "flwr-run.log").read_text()
    assert "round 1: 2/3 EVs replied" in server_log
    assert run["seconds"] < 400


def test_episode_wire_slots_needs_episode_batching() -> None:
    from common.run_config import FlowerRunConfig

    assert FlowerRunConfig.from_flower({"episode-batching": True, "episode-wire": "slots"}).episode_wire == "slots"
    with pytest.raises(ValueError, match="episode-wire 'slots'.*episode-batching"):
        FlowerRunConfig.from_flower({"episode-wire": "slots"})
    with pytest.raises(ValueError, match="episode-wire"):
        FlowerRunConfig.from_flower({"episode-batching": True, "episode-wire": "bulk"})


def test_launch_checks_the_run_config_before_starting_anything(tmp_path) -> None:
    from fedv2g.launch import launch_local

    out = tmp_path / "never"
    with pytest.raises(ValueError, match="episode-wire 'slots'.*episode-batching"):
        launch_local(3, 1, 1, out, episode_wire="slots")
    with pytest.raises(ValueError, match="batch-size"):
        launch_local(3, 1, 1, out, batch_size=0)
    assert not out.exists()
