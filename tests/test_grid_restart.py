"""A grid killed mid-episode and restarted: every EV's round is replayed from its start state, and
the replay buffers hold what an uninterrupted round puts there (client.rounds): the same
transitions, one per slot, none doubled, the same rewards.

Real processes: `fedv2g grid serve` with credentials (the command a launcher runs, grid.spawn.
run_serve_command), and two EV processes, each running client.rounds.train_round on a real
RemoteGridLink, as the ClientApp does. The grid is SIGKILLed in the round's second episode and
started again on the same port (a resumed run's grid, which opens at a round's first episode).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import time
from pathlib import Path

import grpc
import numpy as np
import pytest
from service_helpers import SECRET, free_port, wait_until

from common.proto import grid_pb2 as pb
from common.proto import grid_pb2_grpc as pb_grpc
from common.run_spec import RunSpec
from fedv2g.loopback_launcher import ProcessGroup

pytestmark = pytest.mark.slow  # real processes or whole runs: outside the fast lane

EVS, EPISODES, SLOTS = 2, 2, 24
BETWEEN_EPISODES = "between episodes"  # a kill after an episode closes, before an EV asks for the next
FIELDS = ("obs", "actions", "rewards", "next_obs", "dones")


def run_config(port: int, secret: Path, resume: bool = False) -> RunSpec:
    return RunSpec(num_evs=EVS, episodes_per_round=EPISODES, num_server_rounds=1, learning_starts=24,
                   batch_size=16, gradient_steps=2, slot_deadline_s=30.0, first_slot_deadline_s=120.0,
                   grid_address=f"127.0.0.1:{port}", grid_secret_file=str(secret), resume=resume)


def ev_round_main(cfg: RunSpec, k: int, out: str, pause: tuple[int | str, str] | None) -> None:
    """EV k's round 0 (a fresh agent, the fleet's first model), its replay buffer and rewards to `out`.

    With `pause` = (where, folder), the EV's first link stops before submitting slot `where` of the
    round's second episode, or with `where` = BETWEEN_EPISODES before asking the grid for that
    episode: it writes `folder`/paused and waits for `folder`/go, so the test kills the grid there
    whatever the machine's speed (the other EV waits on the grid's barrier)."""
    import torch

    from client.envs.remote_grid import RemoteGridLink
    from client.rounds import train_round
    from grid.membership import ev_token

    def wait_here(episode: int, where: int | str) -> None:
        if pause is not None and (episode, where) == (1, pause[0]) and not (Path(pause[1]) / "go").exists():
            (Path(pause[1]) / "paused").touch()
            while not (Path(pause[1]) / "go").exists():
                time.sleep(0.02)

    class PausingLink(RemoteGridLink):
        def begin_episode(self, episode, n_slots):  # type: ignore[no-untyped-def]
            wait_here(episode, BETWEEN_EPISODES)
            return super().begin_episode(episode, n_slots)

        def exchange(self, episode, slot, ev_bus_ids, ev_power_mw):  # type: ignore[no-untyped-def]
            wait_here(episode, slot)
            return super().exchange(episode, slot, ev_bus_ids, ev_power_mw)

    torch.set_num_threads(1)
    ev_id = f"ev-{k}"
    done = train_round(cfg, k, 0, EPISODES, None, None,
                       lambda: PausingLink(cfg.grid_address, ev_id, None, ev_token(SECRET, ev_id), timeout_s=60),
                       backoff_s=(1.0, 2.0), grid_wait_s=120.0)
    replay = done.agent.replay.state_dict()
    np.savez(out, tries=done.tries, sums=np.array(done.sum), **{f: replay[f].numpy() for f in FIELDS})


def start_grid(group: ProcessGroup, cfg: RunSpec, name: str):
    from grid.spawn import run_serve_command

    proc = group.start(name, run_serve_command(cfg))
    stub = pb_grpc.GridStub(grpc.insecure_channel(cfg.grid_address))

    def healthy() -> bool:
        assert proc.poll() is None, (group.log_dir / f"{name}.log").read_text()
        try:
            stub.Health(pb.HealthRequest(), timeout=1)
            return True
        except grpc.RpcError:
            return False

    wait_until(healthy, f"{name} answers", timeout_s=60, poll_s=0.2)
    return proc, stub


def fleet_round(tmp_path: Path, *, kill_at: int | str | None) -> list[dict[str, np.ndarray]]:
    """Both EVs' round against one grid; with `kill_at` (a slot, or BETWEEN_EPISODES), the grid dies
    there in the round's second episode and a new one is started on its port."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    port, secret = free_port(), tmp_path / "grid.secret"
    secret.write_bytes(SECRET)
    cfg = run_config(port, secret)
    group = ProcessGroup(tmp_path / "logs")
    ctx = multiprocessing.get_context("spawn")
    try:
        grid, stub = start_grid(group, cfg, "grid")
        pause = None if kill_at is None else (kill_at, str(tmp_path))
        evs = [ctx.Process(target=ev_round_main,
                           args=(cfg, k, str(tmp_path / f"ev-{k}.npz"), pause if k == 0 else None))
               for k in range(EVS)]
        for p in evs:
            p.start()
        if kill_at is not None:
            wait_until((tmp_path / "paused").exists, f"EV 0 reaches episode 1 at {kill_at}", timeout_s=240,
                       poll_s=0.05)
            health = stub.Health(pb.HealthRequest(), timeout=5)
            # EV 0 holds the slot open; between episodes, episode 0 is closed and episode 1's first slot
            # open or not yet opened (EV 1 may not have asked for it yet)
            held = {(0, SLOTS), (1, 0)} if kill_at == BETWEEN_EPISODES else {(1, kill_at)}
            assert (health.episode, health.slot) in held, health
            grid.send_signal(signal.SIGKILL)
            grid.wait(10)
            (tmp_path / "go").touch()  # EV 0 submits to the dead grid; both back off
            time.sleep(1.0)
            start_grid(group, run_config(port, secret, resume=True), "grid-restarted")
        for p in evs:
            p.join(300)
            assert p.exitcode == 0, f"EV process exit code {p.exitcode}; logs in {group.log_dir}"
        return [dict(np.load(tmp_path / f"ev-{k}.npz")) for k in range(EVS)]
    finally:
        for p in multiprocessing.active_children():
            p.kill()
        group.stop()


@pytest.fixture(scope="module")
def clean_round(tmp_path_factory) -> list[dict[str, np.ndarray]]:
    return fleet_round(tmp_path_factory.mktemp("clean"), kill_at=None)


@pytest.mark.parametrize("kill_at", [10, BETWEEN_EPISODES])
def test_a_grid_killed_mid_round_costs_a_replayed_round_and_no_transition(clean_round, kill_at, tmp_path):
    """Killed at slot 10 of the round's second episode, or between its two episodes (every EV has
    closed the first; EV 0 has yet to ask for the second, which the Episode call's failure tells it)."""
    clean = clean_round
    killed = fleet_round(tmp_path / "killed", kill_at=kill_at)
    for k in range(EVS):
        assert int(clean[k]["tries"]) == 1 and int(killed[k]["tries"]) >= 2, (clean[k]["tries"], killed[k]["tries"])
        assert clean[k]["rewards"].shape[1] == EPISODES * SLOTS  # one transition per slot, none doubled
        for f in ("obs", "actions", "next_obs", "dones"):  # what the EV's own world and policy make: bit for bit
            assert np.array_equal(clean[k][f], killed[k][f]), f"EV {k}: replay buffer's {f} differs"
        # the rewards hold the grid's g_t terms, which two grid processes may round apart in the last digits
        np.testing.assert_allclose(killed[k]["rewards"], clean[k]["rewards"], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(killed[k]["sums"], clean[k]["sums"], rtol=1e-9, atol=1e-9)


def grid_processes(port: int) -> list[int]:
    """The pids of `fedv2g grid serve` processes on `port`."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\0") if entry.name.isdigit() else []
        except OSError:
            continue
        if b"grid" in cmd and b"serve" in cmd and str(port).encode() in cmd:
            found.append(int(entry.name))
    return found


def kill_the_grid_in(address: str, episode: int, killed: list[int]) -> None:
    """Once the grid at `address` reaches slot 2 of `episode` (a round's first: the round's second
    episode still needs the grid, so the EVs notice wherever the kill lands), SIGKILL every grid
    process on its port; their pids go to `killed`."""
    stub = pb_grpc.GridStub(grpc.insecure_channel(address))

    def reached() -> bool:
        try:
            health = stub.Health(pb.HealthRequest(), timeout=2)
        except grpc.RpcError:
            return False
        return health.episode == episode and health.slot >= 2

    wait_until(reached, f"episode {episode} reaches slot 2", timeout_s=600, poll_s=0.02)
    killed.extend(grid_processes(int(address.rsplit(":", 1)[1])))
    for pid in killed:
        os.kill(pid, signal.SIGKILL)


def test_the_server_app_restarts_its_grid_and_the_run_ends_where_an_uninterrupted_one_does(tmp_path,
                                                                                            local_engine_rewards):
    """The Simulation Engine's run (`flwr run .`, grid-spawn): the ServerApp's grid is SIGKILLed in
    round 1's first episode (the second still needs the grid, so the EVs notice whenever the kill
    lands); the ServerApp starts it again, every EV replays round 1 from its state
    of round 0, and the run's rewards equal the local engine's uninterrupted run (as the distributed
    path does, tests/test_distributed_equivalence.py)."""
    from distributed_helpers import BATCH, EPISODES, EVS, LOOP, ROUNDS
    from sim_helpers import flwr_sim_run

    grid_port = free_port()
    killed: list[int] = []

    run = flwr_sim_run(tmp_path, EVS, {
        "num-server-rounds": ROUNDS, "episodes-per-round": EPISODES, "num-evs": EVS, "batch-size": BATCH,
        "learning-starts": LOOP["learning_starts"], "gradient-steps": LOOP["gradient_steps"],
        "grid-spawn": True, "grid-address": f"127.0.0.1:{grid_port}", "first-slot-deadline-s": 150.0,
        "out-dir": str(tmp_path / "server"), "state-dir": str(tmp_path / "state"),
    }, during=lambda: kill_the_grid_in(f"127.0.0.1:{grid_port}", EPISODES, killed))
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert killed, "no grid process was found to kill"
    rounds = [json.loads((tmp_path / "server" / f"round-{r:03d}.json").read_text())["replies"] for r in range(ROUNDS)]
    assert [r["tries"] for r in rounds[0]] == [1] * EVS and all(r["tries"] >= 2 for r in rounds[1])
    dist = np.concatenate([np.mean([r["sum"] for r in replies], axis=0) for replies in rounds])
    np.testing.assert_allclose(dist, local_engine_rewards, rtol=1e-5, atol=1e-5)
