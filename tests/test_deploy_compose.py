"""docker-compose.yml: it validates, it is deploy/compose.py's output, and its services run.

No Docker engine is needed: the last tests start each compose service's command as a local process,
in dependency order, with container host names and ports mapped to 127.0.0.1 and free ports, and
container paths mapped to a per-service folder whose mount points link to one folder per volume.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType

import pytest
import yaml
from repo_paths import REPO

from common.processes import stop_tree

COMPOSE_FILE = REPO / "docker-compose.yml"
DOCKER_COMPOSE = shutil.which("docker-compose") or "/usr/bin/docker-compose"
EVS = 3
TINY = {"FEDV2G_NUM_SERVER_ROUNDS": "1", "FEDV2G_EPISODES_PER_ROUND": "1", "FEDV2G_LEARNING_STARTS": "24",
        "FEDV2G_BATCH_SIZE": "16", "FEDV2G_GRADIENT_STEPS": "1", "FEDV2G_FIRST_SLOT_DEADLINE_S": "120",
        "FEDV2G_SEED": "3"}


def _compose_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("deploy_compose", REPO / "deploy" / "compose.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


compose = _compose_module()


def interpolate(node: object, env: dict[str, str]) -> object:
    """Compose's `${VAR:-default}` (the only form deploy/compose.py writes) over a parsed file."""
    if isinstance(node, dict):
        return {k: interpolate(v, env) for k, v in node.items()}
    if isinstance(node, list):
        return [interpolate(v, env) for v in node]
    if isinstance(node, str):
        out = re.sub(r"\$\{(\w+):-([^}]*)\}", lambda m: env.get(m[1]) or m[2], node)
        assert "$" not in out, f"unexpected interpolation syntax in {node!r}"
        return out
    return node


def _docker_compose_config(path: Path, env: dict[str, str]) -> dict:
    if not Path(DOCKER_COMPOSE).exists():
        pytest.skip("docker-compose (Debian's 1.29, deploy/setup.sh installs it) is not installed")
    clean = {k: v for k, v in os.environ.items() if not k.startswith("FEDV2G_")}
    res = subprocess.run([DOCKER_COMPOSE, "-f", str(path), "config"], capture_output=True, text=True,
                         env={**clean, **env}, timeout=60, check=False)
    assert res.returncode == 0, res.stderr
    return yaml.safe_load(res.stdout)


# ---------------------------------------------------------------- the file -------------------------------------


def test_docker_compose_validates_the_committed_file():
    config = _docker_compose_config(COMPOSE_FILE, {})
    assert {f"supernode-{k}" for k in range(30)} <= set(config["services"])
    assert {"credentials", "grid", "superlink", "serverapp", "run"} <= set(config["services"])
    # every EV container's gRPC client starts with common/grpc_tuning.py's setting
    assert all(config["services"][f"supernode-{k}"]["environment"]["GRPC_EXPERIMENTS"] == "-event_engine_client"
               for k in range(30))


def test_docker_compose_validates_the_insecure_stack(tmp_path):
    # its SuperLink and run mount nothing: an empty list (compose refuses `volumes: {}`)
    path = tmp_path / "docker-compose.yml"
    path.write_text(compose.compose(EVS, secure=False))
    services = _docker_compose_config(path, {})["services"]
    assert "register" not in services and {f"supernode-{k}" for k in range(EVS)} <= set(services)
    assert not services["superlink"].get("volumes") and not services["run"].get("volumes")


def test_the_file_has_no_yaml_aliases():
    # services() shares its depends_on dicts: each service's is written in full
    assert not re.search(r"(^|\s)[&*]id\d+", COMPOSE_FILE.read_text(), re.M)


def test_our_interpolation_is_docker_compose_s(tmp_path):
    path = tmp_path / "docker-compose.yml"
    path.write_text(compose.compose(EVS))
    theirs = _docker_compose_config(path, TINY)["services"]
    ours = interpolate(yaml.safe_load(path.read_text()), TINY)["services"]
    for name, service in ours.items():
        assert theirs[name]["command"] == service["command"], name
        assert theirs[name].get("environment", {}) == service.get("environment", {}), name


def test_committed_file_is_the_script_s_output_for_30_evs():
    assert COMPOSE_FILE.read_text() == compose.compose(30), "run: .venv/bin/python deploy/compose.py --num-evs 30"


def test_script_writes_n_supernodes(tmp_path):
    out = tmp_path / "c.yml"
    res = subprocess.run([sys.executable, str(REPO / "deploy" / "compose.py"), "--num-evs", "3", "--out", str(out)],
                         capture_output=True, text=True, timeout=60, check=False)
    assert res.returncode == 0, res.stderr
    services = yaml.safe_load(out.read_text())["services"]
    assert sorted(s for s in services if s.startswith("supernode-")) == ["supernode-0", "supernode-1", "supernode-2"]
    assert "num-evs=3 " in services["run"]["command"][-2]
    grid = services["grid"]["command"]
    assert grid[grid.index("--run-config") + 1] == services["run"]["command"][-2]  # one text for both


def test_script_rejects_a_bad_fleet_size(tmp_path):
    res = subprocess.run([sys.executable, str(REPO / "deploy" / "compose.py"), "--num-evs", "0", "--out",
                          str(tmp_path / "c.yml")], capture_output=True, text=True, timeout=60, check=False)
    assert res.returncode == 2 and "--num-evs must be between 1 and" in res.stderr and "got 0" in res.stderr
    assert not (tmp_path / "c.yml").exists()


def test_each_ev_mounts_only_its_own_credential_volume():
    services = yaml.safe_load(COMPOSE_FILE.read_text())["services"]
    holders = {name for name, s in services.items() if any(v.startswith("grid-secret:") for v in s.get("volumes", []))}
    assert holders == {"credentials", "grid"}
    for k in range(30):
        volumes = [v.split(":")[0] for v in services[f"supernode-{k}"]["volumes"]]
        assert [v for v in volumes if v.startswith(("ev-", "grid"))] == [f"ev-{k}"]
    assert "grid-token=" not in COMPOSE_FILE.read_text()  # tokens come from volumes, never from the file


def test_the_grid_and_every_supernode_are_started_again_after_a_crash_and_no_one_shot_service_is():
    """A crashed grid serves again as a resumed run's grid; a SuperNode started again before the SuperLink lets
    its old session go is refused and must try again (deploy/compose.py). A one-shot service (credentials,
    register, the run) started again would redo what it did."""
    services = yaml.safe_load(COMPOSE_FILE.read_text())["services"]
    restarted = {name for name, s in services.items() if s.get("restart") == "on-failure"}
    assert restarted == {"grid", *(f"supernode-{k}" for k in range(30))}
    assert all(s.get("restart") in (None, "on-failure") for s in services.values())


def test_image_disables_telemetry_updates_and_runtime_installs():
    env = dockerfile_env()
    assert {k: env.get(k) for k in ("FLWR_TELEMETRY_ENABLED", "FLWR_DISABLE_UPDATE_CHECK",
                                    "FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION")} == {
        "FLWR_TELEMETRY_ENABLED": "0", "FLWR_DISABLE_UPDATE_CHECK": "1",
        "FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION": "1"}
    text = (REPO / "deploy" / "Dockerfile").read_text()
    assert "ARG BASE=python:3.11-slim-bookworm" in text and "bash deploy/setup.sh" in text  # the default online


def dockerfile_env() -> dict[str, str]:
    """The Dockerfile's ENV values, except those built from others ($PATH)."""
    text = (REPO / "deploy" / "Dockerfile").read_text().replace("\\\n", " ")
    env: dict[str, str] = {}
    for line in text.splitlines():
        if line.startswith("ENV "):
            for item in shlex.split(line[4:]):
                key, _, value = item.partition("=")
                if "$" not in value:
                    env[key] = value
    return env


# ---------------------------------------------------------------- the services as local processes ------------


class LocalCompose:
    """The services of a parsed compose file as local processes."""

    def __init__(self, services: dict, tmp: Path) -> None:
        self.services, self.tmp = services, tmp
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: list = []
        listen = [(name, int(s["command"][s["command"].index("--port") + 1]))
                  for name, s in services.items() if "--port" in s["command"]]
        self.ports = dict(zip(listen, free_ports(len(listen)), strict=True))

    def mounts(self, name: str) -> dict[str, Path]:
        """Mount point -> host folder. The run's paths (run config) are read by the ServerApp and the
        ClientApps in other containers: its root gets every mount point that is the same volume wherever
        it is mounted (not the per-EV volumes, whose state-dir is then shared here)."""
        if name == "run":
            views = [self.mounts(other) for other in self.services if other != "run"]
            every = {t: h for view in views for t, h in view.items()}
            return {t: h for t, h in every.items() if all(view.get(t, h) == h for view in views)}
        out = {}
        for spec in self.services[name].get("volumes", []):
            source, target = spec.split(":")[:2]
            if spec.endswith(":ro") and source.startswith(".") and (REPO / source).is_dir():
                out[target] = REPO / source  # a read-only bind of the project's own files (the prices)
            elif source.startswith((".", "/")):
                out[target] = self.tmp / "binds" / source.strip("./").replace("/", "_")
            else:
                out[target] = self.tmp / "volumes" / source
        return out

    def root(self, name: str) -> Path:
        """The service's filesystem: container path P is root/P; each mount point links to its volume."""
        root = self.tmp / "roots" / name
        if not root.exists():
            for target, host in self.mounts(name).items():
                host.mkdir(parents=True, exist_ok=True)
                link = root / target.lstrip("/")
                link.parent.mkdir(parents=True, exist_ok=True)
                link.symlink_to(host, target_is_directory=True)
            root.mkdir(parents=True, exist_ok=True)
        return root

    def local(self, name: str, text: str) -> str:
        root = self.root(name)
        text = re.sub(r"(?<![\w./-])/app(?=[/\"\s]|$)", str(REPO), text)
        text = re.sub(r"(?<![\w./-])(?=/var/lib/fedv2g(?:[/\"\s]|$))", str(root), text)
        text = re.sub(r"\b([\w-]+):(\d+)\b", lambda m: (f"127.0.0.1:{self.ports[m[1], int(m[2])]}"
                                                        if (m[1], int(m[2])) in self.ports else m[0]), text)
        return "127.0.0.1" if text == "0.0.0.0" else text

    def command(self, name: str) -> list[str]:
        cmd = [self.local(name, arg) for arg in self.services[name]["command"]]
        if "--port" in cmd:
            i = cmd.index("--port") + 1
            cmd[i] = str(self.ports[name, int(cmd[i])])
        return cmd

    def env(self, name: str) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith(("FEDV2G_", "FLWR_"))}
        env["PATH"] = f"{Path(sys.executable).parent}:{env.get('PATH', '')}"
        own = {**dockerfile_env(), **self.services[name].get("environment", {})}
        return {**env, **{k: self.local(name, str(v)) for k, v in own.items()}}

    def start(self, name: str) -> subprocess.Popen:
        for dep, cond in self.services[name].get("depends_on", {}).items():
            if cond["condition"] == "service_completed_successfully":
                rc = self.procs[dep].wait(90)
                assert rc == 0, f"{dep} exited with {rc}: {self.log(dep)}"
        log = (self.tmp / f"{name}.log").open("w")
        self.logs.append(log)
        proc = subprocess.Popen(self.command(name), env=self.env(name), cwd=self.root(name), stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()[-4000:]

    def stop(self) -> None:
        """Stop every process started, children included (also those that left the group)."""
        stop_tree([p.pid for p in self.procs.values() if p.poll() is None])  # reaped pids may be reused
        for proc in self.procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(5)
        for log in self.logs:
            log.close()


def free_ports(n: int) -> list[int]:
    from fedv2g.loopback_launcher import free_ports as launch_free_ports

    return launch_free_ports(n)


def topological(services: dict) -> list[str]:
    order: list[str] = []

    def visit(name: str) -> None:
        if name not in order:
            for dep in services[name].get("depends_on", {}):
                visit(dep)
            order.append(name)

    for name in services:
        visit(name)
    return order


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("compose")
    services = interpolate(yaml.safe_load(compose.compose(EVS)), TINY)["services"]
    system = LocalCompose(services, tmp)
    one_shot = {dep for s in services.values() for dep, cond in s.get("depends_on", {}).items()
                if cond["condition"] == "service_completed_successfully"}  # credentials, register
    t0 = time.monotonic()
    try:
        for name in topological(services):
            system.start(name)
        intruders = try_intruders(system)  # while the stack runs: what it refuses
        run, deadline = system.procs["run"], time.monotonic() + 300
        while run.poll() is None and time.monotonic() < deadline:
            for name, proc in system.procs.items():
                if name not in one_shot and name != "run" and proc.poll() is not None:
                    pytest.fail(f"{name} exited with {proc.returncode}:\n{system.log(name)}")
            time.sleep(0.5)
        rc = run.poll()
        seconds = time.monotonic() - t0
        logs = {name: system.log(name) for name in services}
    finally:
        system.stop()
    assert rc is not None, f"the run did not finish in 300 s:\n{logs['run']}\n{logs['superlink']}"
    return {"rc": rc, "seconds": seconds, "logs": logs, "system": system, "intruders": intruders}


def try_intruders(system: LocalCompose) -> dict[str, tuple[int | None, str]]:
    """Clients the secure stack must refuse, tried once it has registered its SuperNodes: a SuperNode
    with a key of its own (not registered), a SuperNode without the stack's CA, and gRPC clients of
    the grid in plaintext and without the CA. (exit code, log or status) of each."""
    import grpc
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    from common.proto import grid_pb2 as pb
    from common.proto import grid_pb2_grpc as pb_grpc

    assert system.procs["register"].wait(120) == 0, system.log("register")
    link = f"127.0.0.1:{system.ports['superlink', compose.LINK_PORT]}"
    ca = system.tmp / "volumes" / "ca" / "ca.pem"
    key = system.tmp / "intruder.key"
    key.write_bytes(ec.generate_private_key(ec.SECP384R1()).private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.OpenSSH, serialization.NoEncryption()))
    supernode = [str(Path(sys.executable).parent / "flower-supernode"), "--superlink", link, "--max-retries", "0",
                 "--node-config", "partition-id=0 num-partitions=3"]
    tries = {"unregistered-key": [*supernode, "--root-certificates", str(ca), "--auth-supernode-private-key",
                                  str(key), "--port", str(free_ports(1)[0])],
             "no-ca": [*supernode, "--auth-supernode-private-key", str(system.tmp / "volumes" / "ev-0" / "node.key"),
                       "--port", str(free_ports(1)[0])]}
    # flower-supernode logs its fatal error ("Exit Code: N") but its SuperExec child keeps it alive a while:
    # each try ends at that line (or its exit, or 60 s), then it is stopped.
    logs = {name: system.tmp / f"intruder-{name}.log" for name in tries}
    procs = {name: subprocess.Popen(cmd, stdout=logs[name].open("w"), stderr=subprocess.STDOUT,
                                    env=system.env("supernode-0"), start_new_session=True)
             for name, cmd in tries.items()}
    out: dict[str, tuple[int | None, str]] = {}
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not all(
            p.poll() is not None or "Exit Code:" in logs[n].read_text() for n, p in procs.items()):
        time.sleep(0.2)
    stop_tree([p.pid for p in procs.values() if p.poll() is None])
    for name, proc in procs.items():
        proc.wait(10)
        out[name] = (proc.returncode, logs[name].read_text())
    grid = f"127.0.0.1:{system.ports['grid', compose.GRID_PORT]}"
    for name, channel in [("grid-plaintext", grpc.insecure_channel(grid)),
                          ("grid-no-ca", grpc.secure_channel(grid, grpc.ssl_channel_credentials()))]:
        try:
            pb_grpc.GridStub(channel).Health(pb.HealthRequest(), timeout=10)
            out[name] = (0, "Health answered")
        except grpc.RpcError as exc:
            out[name] = (1, f"{exc.code().name}: {exc.details()}")
        finally:
            channel.close()
    return out


@pytest.mark.slow
def test_every_service_starts_and_the_run_completes(local_run):
    assert local_run["rc"] == 0, local_run["logs"]["run"]
    out = local_run["system"].tmp / "binds" / "runs_compose"
    assert (out / "global-round-000.npz").is_file(), sorted(p.name for p in out.iterdir())
    print(f"compose services as local processes: {local_run['seconds']:.1f} s")


@pytest.mark.slow
def test_every_ev_took_part_with_its_own_token(local_run):
    out = local_run["system"].tmp / "binds" / "runs_compose"
    replies = json.loads((out / "round-000.json").read_text())["replies"]
    assert sorted(r["ev"] for r in replies) == list(range(EVS))  # the grid accepted each EV's credential
    from grid.bootstrap import read_secret
    from grid.membership import ev_token

    volumes = local_run["system"].tmp / "volumes"
    secret = read_secret(volumes / "grid-secret" / "grid.secret")
    assert secret is not None
    from cryptography.hazmat.primitives import serialization

    for k in range(EVS):
        ev = volumes / f"ev-{k}"
        assert sorted(p.name for p in ev.iterdir() if p.is_file()) == ["grid-token", "node.key"]
        assert (ev / "grid-token").read_text().strip() == ev_token(secret, f"ev-{k}")
        public = serialization.load_ssh_private_key((ev / "node.key").read_bytes(), None).public_key()
        registered = (volumes / "node-keys" / f"ev-{k}.pub").read_bytes().strip()
        assert public.public_bytes(serialization.Encoding.OpenSSH, serialization.PublicFormat.OpenSSH) == registered


@pytest.mark.slow
def test_the_stack_runs_with_tls_and_supernode_authentication(local_run):
    services = local_run["system"].services
    assert "--enable-supernode-auth" in services["superlink"]["command"]
    assert "--insecure" not in str({name: s["command"] for name, s in services.items()})
    logs = {name: (local_run["system"].tmp / f"{name}.log").read_text() for name in ("grid", "superlink")}
    assert "(TLS)" in logs["grid"] and "running on https://" in logs["superlink"]


@pytest.mark.slow
def test_a_supernode_whose_key_is_not_registered_is_refused(local_run):
    _, log = local_run["intruders"]["unregistered-key"]
    assert "Failed to activate SuperNode" in log and "Exit Code: 305" in log, log[-2000:]
    assert sorted(r["ev"] for r in json.loads((local_run["system"].tmp / "binds" / "runs_compose" /
                                               "round-000.json").read_text())["replies"]) == list(range(EVS))


@pytest.mark.slow
def test_a_client_without_the_stack_s_ca_cannot_connect(local_run):
    _, log = local_run["intruders"]["no-ca"]
    assert "CERTIFICATE_VERIFY_FAILED" in log and "Exit Code: 305" in log, log[-2000:]
    for name in ("grid-plaintext", "grid-no-ca"):
        rc, detail = local_run["intruders"][name]
        assert rc == 1 and detail.startswith("UNAVAILABLE"), (name, detail)


def test_the_insecure_stack_is_an_explicit_choice(tmp_path):
    secure = yaml.safe_load(compose.compose(EVS))["services"]
    insecure = yaml.safe_load(compose.compose(EVS, secure=False))["services"]
    assert "register" in secure and "register" not in insecure
    assert "--insecure" in insecure["superlink"]["command"] and "--insecure" not in secure["superlink"]["command"]
    assert compose.compose(EVS, secure=False).splitlines()[1].startswith("# INSECURE")


@pytest.mark.slow
def test_grid_reads_prices_from_the_mounted_folder(local_run):
    # By default the project's packaged ISO-NE prices are mounted at the grid's and every EV's price folder.
    log = local_run["logs"]["grid"]
    assert "fedv2g.grid prices: real prices from" in log and "var/lib/fedv2g/prices: 1 file(s)" in log, log[:2000]


@pytest.mark.slow
def test_each_ev_saved_its_local_state(local_run):
    state = local_run["system"].tmp / "roots" / "run" / "var" / "lib" / "fedv2g" / "ev" / "state"
    assert sorted(p.name for p in state.iterdir()) == [f"ev-{k}" for k in range(EVS)]
    for k in range(EVS):
        assert [p.name for p in (state / f"ev-{k}").iterdir()] == ["round-000.pt"]
