"""`docker compose up` in real containers: the image built with Podman, the secure 3-EV stack run to the end
through faults together.

What runs: `deploy/podman-build.sh` (the image; its base made from Debian's packages when no
registry is reachable), `deploy/compose.py --num-evs 3` into a temporary file with its loopback override
(every service on the host's network, so the traffic stays on loopback), then Debian's
`docker-compose` 1.29 against `podman system service` (the Docker API; docker-compose honours
`service_completed_successfully`, which the credentials and register steps need and podman-compose
1.0.3 ignores): `up -d` of a run of 3 rounds, the faults on the way (the grid's process SIGKILLed in
round 0 and again in round 1, which the grid container's restart policy recovers; a SuperNode's
container killed and started; a `down` mid-round and `FEDV2G_RESUME=true` up), the `run` container
waited for, `down -v`. TLS and SuperNode authentication are on (the stack's default). Needs root,
podman, debootstrap (apt-get install podman runc debootstrap uidmap fuse-overlayfs slirp4netns);
skipped with the reason where they are missing.

    .venv/bin/python -m pytest -q tests/test_deploy_compose_containers.py
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid

import numpy as np
import pytest
from repo_paths import REPO

# The fleet (FEDV2G_COMPOSE_TEST_EVS=30 brings up the default 30-EV stack; its figures are in the README).
EVS = int(os.environ.get("FEDV2G_COMPOSE_TEST_EVS", "3"))
# Three rounds of four episodes: the grid is killed once round 0's episode 0 has closed and again once round 1's
# has, and the round's episodes 1-3 leave each kill time to land in its round; the stack goes down inside round 2.
RUN = {"FEDV2G_NUM_SERVER_ROUNDS": "3", "FEDV2G_EPISODES_PER_ROUND": "4", "FEDV2G_LEARNING_STARTS": "24",
       "FEDV2G_BATCH_SIZE": "16", "FEDV2G_GRADIENT_STEPS": "1", "FEDV2G_SEED": "3",
       "FEDV2G_FIRST_SLOT_DEADLINE_S": str(max(120, 10 * EVS))}  # 30 ClientApps take minutes to start
PER_ROUND = int(RUN["FEDV2G_EPISODES_PER_ROUND"])

pytestmark = pytest.mark.slow


def _missing() -> str | None:
    for tool in ("podman", "debootstrap", "docker-compose"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (apt-get install podman runc debootstrap docker-compose ...)"
    if os.geteuid() != 0:
        return "building the base image with debootstrap needs root"
    return None


@pytest.fixture(scope="module")
def docker_api(tmp_path_factory):
    """`podman system service` on a socket of its own: the Docker API docker-compose talks to."""
    reason = _missing()
    if reason:
        pytest.skip(reason)
    sock = tmp_path_factory.mktemp("podman") / "podman.sock"
    service = subprocess.Popen(["podman", "system", "service", "--time=0", f"unix://{sock}"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 30
    while not sock.exists():
        assert service.poll() is None and time.monotonic() < deadline, "podman system service did not start"
        time.sleep(0.2)
    yield f"unix://{sock}"
    service.terminate()
    service.wait(10)


def compose_project(tmp, name: str, settings: dict[str, str], docker_api: str):
    """The EVS-EV compose file and its loopback override in `tmp`, a project of its own named `name`-<hex>, and
    its run's out folder: (the docker-compose command, its environment with `settings`, out, project)."""
    compose_file, override = tmp / "docker-compose.yml", tmp / "loopback.yml"
    subprocess.run([sys.executable, str(REPO / "deploy" / "compose.py"), "--num-evs", str(EVS), "--out",
                    str(compose_file), "--loopback-override", str(override)], check=True, capture_output=True)
    project = f"{name}-{uuid.uuid4().hex[:8]}"
    out = tmp / "out"
    out.mkdir()
    env = {**{k: v for k, v in os.environ.items() if not k.startswith("FEDV2G_")}, **settings,
           "FEDV2G_OUT": str(out), "DOCKER_HOST": docker_api}
    dc = ["docker-compose", "-p", project, "--project-directory", str(REPO), "-f", str(compose_file), "-f",
          str(override)]
    return dc, env, out, project


def idle_ev_slots(logs: str) -> list[tuple[int, int]]:
    """(idle EV-slots, EV-slots) of each episode the grid closed, from its log lines, in order."""
    return [(int(i), int(n)) for i, n in re.findall(r"fedv2g\.grid episode \d+: .* (\d+) idle EV-slots of (\d+)", logs)]


def idle_share(idle: list[tuple[int, int]]) -> float:
    return sum(i for i, _ in idle) / max(1, sum(n for _, n in idle))


def follow_until(container: str, pattern: str, timeout_s: float = 600) -> bool:
    """Follow a container's log as it is written (`podman logs -f`) until a line matches `pattern` (False: it never
    did within `timeout_s`). Polling the log took up to seconds a look on a busy machine, and a small fleet's
    round could end before a kill placed by it."""
    follow = subprocess.Popen(["podman", "logs", "-f", container], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True)
    timer = threading.Timer(timeout_s, follow.kill)
    timer.start()
    try:
        return any(re.search(pattern, line) for line in follow.stdout or ())
    finally:
        timer.cancel()
        follow.kill()
        follow.wait(10)


def kill_container_pid(container: str) -> int:
    """SIGKILL a container's process from the host: a crash, which its restart policy answers (a `podman kill`
    or `stop` is the user's own stop, which the policy leaves alone)."""
    pid = int(subprocess.run(["podman", "inspect", "--format", "{{.State.Pid}}", container], capture_output=True,
                             text=True, check=True).stdout)
    os.kill(pid, signal.SIGKILL)
    return pid


def sample_peak_memory(project: str, peak: dict[str, float], stop: threading.Event) -> None:
    """Each of the project's containers' peak memory (MB, `podman stats`) into `peak` until `stop` is set."""
    units = {"B": 1e-6, "kB": 1e-3, "KB": 1e-3, "MB": 1.0, "GB": 1e3, "KiB": 1.024e-3, "MiB": 1.048576,
             "GiB": 1073.741824}
    while not stop.is_set():
        stats = subprocess.run(["podman", "stats", "--no-stream", "--format", "{{.Name}} {{.MemUsage}}"],
                               capture_output=True, text=True, check=False).stdout
        for line in stats.splitlines():
            name, _, usage = line.partition(" ")
            used = usage.split("/")[0].strip()
            number = used.rstrip("kKMGiB")
            if name.startswith(project) and number:
                unit = used[len(number):]
                peak[name[len(project) + 1:]] = max(peak.get(name[len(project) + 1:], 0.0),
                                                    float(number) * units.get(unit, 0.0))
        stop.wait(2)


def failures(logs: str) -> str:
    """The stack's log lines that say why an EV or a reply failed (the whole log is in the stack's folder)."""
    lines = [line for line in logs.splitlines()
             if any(w in line for w in ("Error", "error", "Traceback", "left out", "the round runs again"))]
    return "\n".join(lines)[-5000:]


def container_log(container: str) -> str:
    """A container's whole log, its process's stdout and stderr (every start of it: a restart appends)."""
    return subprocess.run(["podman", "logs", container], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          check=False).stdout


class LogFollower:
    """`podman logs -f container` into `path` until the container stops; `read()` waits for that, then reads."""

    def __init__(self, container: str, path) -> None:
        self.path = path
        with path.open("w") as out:
            self.proc = subprocess.Popen(["podman", "logs", "-f", container], stdout=out, stderr=subprocess.STDOUT)

    def read(self, timeout_s: float = 30) -> str:
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        return self.path.read_text(errors="replace")


def wait_for(predicate, what: str, timeout_s: float = 600) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"{what} never came"
        time.sleep(0.5)


@pytest.fixture(scope="module")
def image(docker_api):
    """`deploy/podman-build.sh`: fedv2g:local, its size and build time."""
    t0 = time.monotonic()
    build = subprocess.run(["bash", str(REPO / "deploy" / "podman-build.sh")], capture_output=True, text=True,
                           timeout=1800, check=False)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    size = int(subprocess.run(["podman", "image", "inspect", "--format", "{{.Size}}", "fedv2g:local"],
                              capture_output=True, text=True, check=True).stdout)
    print(f"image {size / 1e9:.2f} GB, built in {time.monotonic() - t0:.0f} s")
    return "fedv2g:local"


@pytest.fixture(scope="module")
def stack(docker_api, image, tmp_path_factory):
    """The stack run through its faults: the grid's process SIGKILLed from the host once round 0's first episode
    has closed and again once round 1's has (each time its container's policy restarts it and the EVs replay the
    round), one SuperNode's container killed once round 2's first episode has closed and started again (an edge
    device's power cut), then the stack stopped with `docker compose down` (volumes kept) inside round 2 and the
    run resumed with `FEDV2G_RESUME=true ... up`. What the run left and what each fault did."""
    tmp = tmp_path_factory.mktemp("stack")
    dc, env, out, project = compose_project(tmp, "fedv2g-test", RUN, docker_api)
    grid, node = f"{project}_grid_1", f"{project}_supernode-1_1"
    found: dict[str, object] = {"grid_kills": [], "out": out}
    followers: dict[str, LogFollower] = {}
    peak: dict[str, float] = {}
    stop = threading.Event()
    sampler = threading.Thread(target=sample_peak_memory, args=(project, peak, stop), daemon=True)

    def restarts(container: str = grid) -> int:
        text = subprocess.run(["podman", "inspect", "--format", "{{.RestartCount}}", container], capture_output=True,
                              text=True, check=False).stdout.strip()
        return int(text) if text.isdigit() else 0

    def logs() -> str:
        return subprocess.run([*dc, "logs", "--no-color"], env=env, capture_output=True, text=True, timeout=120,
                              check=False).stdout

    t0 = time.monotonic()
    try:
        up = subprocess.run([*dc, "up", "-d"], env=env, capture_output=True, text=True, timeout=600, check=False)
        assert up.returncode == 0, up.stderr[-3000:]
        found["up_s"] = time.monotonic() - t0
        sampler.start()
        for episode in (0, PER_ROUND):  # round 0's first episode closed, then round 1's: the rest need the grid
            assert follow_until(grid, rf"fedv2g\.grid episode {episode}: \d+ EVs, \d+ slots in "), f"episode {episode}"
            before = restarts()
            found["grid_kills"].append(kill_container_pid(grid))
            wait_for(lambda before=before: restarts() > before, "the grid's restart")
        wait_for(lambda: (out / "global-round-001.npz").exists(), "round 1's checkpoint")
        found["round_files"] = {p.name: p.read_bytes() for p in sorted(out.glob("*round-00[01].*"))}
        found["grid_restarts"] = restarts()
        # Round 2's first episode closed with the whole fleet: then one EV's device loses power. The round can
        # then end only once the SuperLink gives the killed node up (within its heartbeats' patience, a minute),
        # and the stack goes down inside it, seconds later.
        assert follow_until(grid, rf"fedv2g\.grid episode {2 * PER_ROUND}: \d+ EVs, \d+ slots in "), "round 2's"
        found["grid_log_at_node_kill"] = container_log(grid)
        subprocess.run(["podman", "kill", node], check=True, capture_output=True)  # an edge device's power cut
        time.sleep(3)
        subprocess.run(["podman", "start", node], check=True, capture_output=True)
        # `down` removes the containers and their logs: these four are followed from here into files (each
        # follower prints the log so far, then follows it until its container stops)
        followers = {name: LogFollower(f"{project}_{name}_1", tmp / f"{name}.log")
                     for name in ("grid", "supernode-1", "serverapp", "run")}
        # the SuperLink still holds the killed SuperNode online: refused (Flower's exit code 305), its policy
        # starts it again; or it is taken back at once and prints its ID. Both are judged on the start after the
        # kill, once its log has it: the first start's "SuperNode ID" would end the wait at once.
        def refused_or_back() -> bool:
            starts = container_log(node).split("Starting Flower SuperNode")
            return len(starts) > 2 and (restarts(node) >= 1 or "SuperNode ID" in starts[-1])

        wait_for(refused_or_back, "the SuperNode's refusal or its activation", timeout_s=120)
        found["node_restarts"] = restarts(node)
        found["round_2_before_down"] = (out / "round-002.json").exists()
        # At once (no stop grace): this small fleet's episodes take seconds, and in a graceful down's 10 s the
        # ServerApp could finish the round, which is then no resume inside it (as a host's power cut is).
        down = subprocess.run([*dc, "down", "--timeout", "0"], env=env, capture_output=True, text=True, timeout=300,
                              check=False)
        assert down.returncode == 0, down.stderr[-3000:]
        found["logs_before_down"] = {name: follower.read() for name, follower in followers.items()}
        resumed = subprocess.run([*dc, "up", "-d"], env={**env, "FEDV2G_RESUME": "true"}, capture_output=True,
                                 text=True, timeout=600, check=False)
        assert resumed.returncode == 0, resumed.stderr[-3000:]
        wait = subprocess.run(["podman", "wait", f"{project}_run_1"], capture_output=True, text=True, timeout=900,
                              check=False)
        found["run_rc"] = wait.stdout.strip()
        found["run_s"] = time.monotonic() - t0
        found["logs"] = logs()
    finally:
        stop.set()
        for follower in followers.values():
            if follower.proc.poll() is None:
                follower.proc.kill()
                follower.proc.wait()
        found["down"] = subprocess.run([*dc, "down", "-v"], env=env, capture_output=True, text=True, timeout=300,
                                       check=False)
    label = f"label=com.docker.compose.project={project}"
    queries = {"container": ["container", "ls", "-a", "-q", "--filter", label],
               "volume": ["volume", "ls", "-q", "--filter", label],
               "network": ["network", "ls", "-q", "--filter", label],
               "pod": ["pod", "ls", "-q", "--filter", f"name={project}"]}
    found["left"] = {kind: subprocess.run(["podman", *query], capture_output=True, text=True,
                                          check=False).stdout.split() for kind, query in queries.items()}
    made = subprocess.run(["podman", "volume", "ls", "-q"], capture_output=True, text=True, check=False).stdout
    assert project not in made  # the stack's volumes are named after the project: none is left either way
    found["all_logs"] = "\n".join([*dict(found.get("logs_before_down", {})).values(), str(found.get("logs", ""))])
    (tmp / "compose.log").write_text(str(found["all_logs"]))  # the whole stack's logs, for a failure's reader
    # The episodes before the SuperNode's kill and after the resume (the killed EV is idle in between, by design)
    found["idle"] = idle = idle_ev_slots(f"{found.get('grid_log_at_node_kill', '')}\n{found.get('logs', '')}")
    rounds = [line for line in str(found["all_logs"]).splitlines() if "EVs replied in" in line]
    print(f"{EVS} EVs: `up -d` {found['up_s']:.0f} s, to the run's end {found.get('run_s', 0):.0f} s "
          f"(3 rounds, 2 grid kills, a SuperNode killed, a down and a resume); {len(rounds)} rounds closed: {rounds}")
    print(f"idle EV-slots of the episodes the grid closed before the SuperNode's kill and after the resume: "
          f"{sum(i for i, _ in idle)} of {sum(n for _, n in idle)} ({idle_share(idle):.1%}), per episode {idle}")
    print(f"peak memory (MB) {json.dumps({k: round(v) for k, v in sorted(peak.items())})}; "
          f"sum of peaks {sum(peak.values()) / 1e3:.2f} GB")
    return found


def test_the_secure_stack_runs_to_the_end_in_containers(stack):
    assert stack["run_rc"] == "0", failures(str(stack.get("logs", "")))
    logs = str(stack["all_logs"])
    assert "(TLS)" in logs and "running on https://" in logs  # the grid and the SuperLink serve TLS
    assert f"register: {EVS} SuperNode keys registered" in logs
    for r in range(3):
        replies = json.loads((stack["out"] / f"round-{r:03d}.json").read_text())["replies"]
        assert sorted(x["ev"] for x in replies) == list(range(EVS)), failures(logs)


def test_a_grid_killed_mid_round_is_restarted_by_compose_and_the_round_replayed(stack):
    """The grid's process SIGKILLed in rounds 0 and 1: its container's restart policy starts it again, the grid
    finds its restart marker and serves as a resumed run's grid, and every EV replays the round (tries >= 2)."""
    assert len(stack["grid_kills"]) == 2 and stack["grid_restarts"] >= 2
    assert "started again (/var/lib/fedv2g/grid-started exists)" in stack["logs_before_down"]["grid"]
    for r in (0, 1):
        replies = json.loads((stack["out"] / f"round-{r:03d}.json").read_text())["replies"]
        assert all(x["tries"] >= 2 for x in replies), [x["tries"] for x in replies]


def test_a_supernode_killed_and_started_at_once_is_started_again_by_its_policy(stack):
    """Started again within its heartbeats' patience, the SuperLink still holds the killed SuperNode online and
    refuses it (Flower's exit code 305); its container's restart policy keeps starting it until it is taken back."""
    log = stack["logs_before_down"]["supernode-1"]
    assert log.count("Starting Flower SuperNode") >= 2, log[-3000:]  # its first start and the one after the kill
    if "Exit Code: 305" in log:  # refused: its policy started it again
        assert stack["node_restarts"] >= 1, log[-3000:]


def test_late_evs_catch_up_so_few_ev_slots_are_idle(stack):
    """EVs slow to start (ClientApps importing torch on 2 cores), the grid kills' replays and the resume: the first
    slot waits while EVs keep joining, and a late EV catches up; of the episodes the grid closed before the
    SuperNode's kill and after the resume (a killed grid's episode never closes), under 5 % of EV-slots idle."""
    assert len(stack["idle"]) >= 3 * PER_ROUND, stack["idle"]
    assert idle_share(stack["idle"]) < 0.05, stack["idle"]


def test_a_resume_mid_round_completes_the_run_once_and_keeps_the_chain(stack):
    """Two grid crashes replayed, a SuperNode's container killed and started, and a `down` mid-round resumed:
    each round once, rounds 0 and 1 untouched by the resume, the chain of models unbroken, metrics.csv holding
    each (round, EV, episode) of the round files once."""
    out = stack["out"]
    assert not stack["round_2_before_down"]  # the stack went down inside round 2
    rounds = [json.loads((out / f"round-{r:03d}.json").read_text()) for r in range(3)]
    assert {p.name: p.read_bytes() for p in sorted(out.glob("*round-00[01].*"))} == stack["round_files"]
    assert [r["started-from-sha256"] for r in rounds[1:]] == [r["global-sha256"] for r in rounds[:-1]]
    import csv

    with open(out / "metrics.csv") as f:
        rows = sorted((int(x["round"]), int(x["ev"]), int(x["episode_in_round"])) for x in csv.DictReader(f))
    assert rows == sorted((r, x["ev"], j) for r, record in enumerate(rounds) for x in record["replies"]
                          for j in range(len(x["sum"])))


def test_the_global_model_differs_from_the_initial_one(stack):
    from client.agents.config import run_agent_config
    from client.training import first_global_model
    from common.run_spec import RunSpec

    run = RunSpec.from_flower(json.loads((stack["out"] / "run-config.json").read_text()))
    initial = first_global_model(run_agent_config(run), run.seed)
    with np.load(stack["out"] / "global-round-002.npz") as data:
        trained = {k: data[k] for k in data.files}
    assert sorted(trained) == sorted(initial)
    assert all(trained[k].shape == initial[k].shape for k in initial)
    assert any(not np.allclose(trained[k], initial[k]) for k in initial)


def test_down_leaves_no_container_volume_network_or_pod(stack):
    assert stack["down"].returncode == 0, stack["down"].stderr[-2000:]
    assert stack["left"] == {"container": [], "volume": [], "network": [], "pod": []}
