"""Write docker-compose.yml for N EVs: `.venv/bin/python deploy/compose.py --num-evs N [--out docker-compose.yml]`.

Services (one image, deploy/Dockerfile):
  credentials   one-shot (deploy/credentials.py): the stack's CA and the SuperLink's and grid's TLS
                certificates, the grid's secret, and into each EV's own volume its grid token and its
                SuperNode key, so an EV container never sees the secret or another EV's credentials;
  grid          `fedv2g grid serve` over TLS, the world clock;
  superlink     `flower-superlink --isolation process` over TLS with `--enable-supernode-auth`: the Fleet
                and Control APIs, no ServerApp of its own;
  register      one-shot: registers each SuperNode's public key with the SuperLink (`flwr supernode register`);
  serverapp     `flower-superexec` against the SuperLink's Runtime API: it runs the ServerApp of each
                submitted run, whose checkpoints land in ./runs/compose (FEDV2G_OUT);
  supernode-K   one `flower-supernode` per EV with its own key, its node config built from its volume's token;
  run           submits the run (`flwr run /app fedv2g --run-config ... --stream`) and exits when it ends.
Every client checks its server against the stack's CA. `--insecure` writes the stack without TLS and
without SuperNode authentication (for a private network only).

The grid and the run read one run-config text. Each key of pyproject.toml's `[tool.flwr.app.config]`
that the stack does not fix (FIXED_KEYS) is overridable at `docker compose up` time by FEDV2G_ and its
name in capitals (FEDV2G_NUM_SERVER_ROUNDS=5, FEDV2G_EPISODES_PER_ROUND=4, ...); its default is
pyproject's, so regenerate this file when those change.
The standard library and PyYAML (the project's environment has it: flwr depends on it), so run it with
the project's python (.venv/bin/python deploy/compose.py ...).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import tomllib
from pathlib import Path
from types import ModuleType
from typing import TypeAlias

import yaml

REPO = Path(__file__).resolve().parents[1]
IMAGE = "fedv2g:local"
APP = "/app"  # the repository inside the image
DATA = "/var/lib/fedv2g"  # every other path a container uses lives below this
LINK_PORT, NODE_PORT = 9091, 9094
# In the grid container's own files, not a volume: a container started again by its restart policy
# keeps them (the grid finds the marker and serves as a resumed run's grid), a new stack has none.
GRID_RESTART_MARKER = f"{DATA}/grid-started"


def _project_module(path: str) -> ModuleType:
    """A module of the project loaded from its file (one of the standard library only): this script is not part
    of the installed package and imports none of it."""
    spec = importlib.util.spec_from_file_location(Path(path).stem, REPO / path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# The grid and every EV read prices from the same folder: FEDV2G_PRICE_DIR on the host, holding ISO-NE
# CSV files, by default the ISO-NE prices shipped with the project (common.ev_world.shipped_prices).
SHIPPED_PRICES = _project_module("common/ev_world/shipped_prices.py").PACKAGED_FOLDER.as_posix()
PRICES_MOUNT = f"${{FEDV2G_PRICE_DIR:-./{SHIPPED_PRICES}}}:{DATA}/prices:ro"
# Checkpoints and metrics: FEDV2G_OUT on the host, by default ./runs/compose.
OUT_MOUNT = f"${{FEDV2G_OUT:-./runs/compose}}:{DATA}/out"
MAX_EVS = 1000


def _grpc_client_env() -> dict[str, str]:
    """common/grpc_tuning.py's CLIENT_ENV."""
    return dict(_project_module("common/grpc_tuning.py").CLIENT_ENV)

# Run-config keys that the compose stack fixes: where the services meet and keep their files.
FIXED_KEYS = ("num-evs", "grid-address", "grid-spawn", "grid-secret-file", "out-dir", "state-dir", "price-dir")


def env_var(key: str) -> str:
    """The environment variable that overrides run-config key `key` at `docker compose up` time."""
    return "FEDV2G_" + key.upper().replace("-", "_")


Yaml: TypeAlias = dict[str, "Yaml"] | list[str] | str


def pyproject_run_config() -> dict[str, object]:
    """pyproject's run config: the run spec's `simulation` profile (tests/test_common_run_spec.py checks it)."""
    return tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["flwr"]["app"]["config"]


def run_defaults() -> dict[str, object]:
    """pyproject's run config, less the keys the stack fixes: each one is overridable (`env_var`)."""
    return {key: value for key, value in pyproject_run_config().items() if key not in FIXED_KEYS}


# The grid's port: the one of the run spec's grid address (pyproject's).
GRID_PORT = int(str(pyproject_run_config()["grid-address"]).rsplit(":", 1)[1])


def _toml(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return json.dumps(value)  # str -> "..." (TOML basic string), numbers as they are


def _env(key: str, defaults: dict[str, object]) -> str:
    """`${VAR:-default}`: the run-config value, overridable at `docker compose up` time."""
    value = defaults[key]
    return f"${{{env_var(key)}:-{value if isinstance(value, str) else _toml(value)}}}"


def _var(key: str, defaults: dict[str, object]) -> str:
    """`_env`, quoted as a TOML string when the value is one (for --run-config)."""
    return f'"{_env(key, defaults)}"' if isinstance(defaults[key], str) else _env(key, defaults)


def run_config(evs: int, defaults: dict[str, object]) -> str:
    """The run config of the stack, in `flwr run --run-config` syntax: the grid service reads it as the
    run's EVs do (common.task), so every setting reaches both from this one text."""
    fixed = {"num-evs": evs, "grid-address": f"grid:{GRID_PORT}", "grid-spawn": False, "grid-secret-file": "",
             "out-dir": f"{DATA}/out", "state-dir": f"{DATA}/ev/state", "price-dir": f"{DATA}/prices"}
    assert set(fixed) == set(FIXED_KEYS)
    parts = [f"{k}={_var(k, defaults)}" for k in defaults] + [f"{k}={_toml(v)}" for k, v in fixed.items()]
    return " ".join(parts)


def services(evs: int, secure: bool = True) -> dict[str, Yaml]:
    """The stack's services. `secure` (the default): the SuperLink serves TLS and admits only the
    registered SuperNodes (Flower's SuperNode authentication), the grid serves TLS; every client checks
    its server against the stack's CA (deploy/credentials.py). Without it, plaintext and any node."""
    d = run_defaults()
    run = run_config(evs, d)
    ca_file = f"{DATA}/ca/ca.pem"
    ca_mount = [f"ca:{DATA}/ca:ro"] if secure else []
    completed = {"credentials": {"condition": "service_completed_successfully"}}
    tls_to_link = ["--root-certificates", ca_file] if secure else ["--insecure"]
    credential_dirs = ("ca", "ca-key", "grid", "superlink", "keys", "evs")  # each at DATA/<name>
    credentials: Yaml = {
        "build": {"context": ".", "dockerfile": "deploy/Dockerfile"}, "image": IMAGE,
        "command": ["python", f"{APP}/deploy/credentials.py", "--num-evs", str(evs),
                    *[a for name in credential_dirs for a in (f"--{name}-dir", f"{DATA}/{name}")],
                    *([] if secure else ["--insecure"])],
        "volumes": [f"grid-secret:{DATA}/grid"] + [f"ev-{k}:{DATA}/evs/ev-{k}" for k in range(evs)]
        + ([f"ca:{DATA}/ca", f"ca-key:{DATA}/ca-key", f"superlink-tls:{DATA}/superlink", f"node-keys:{DATA}/keys"]
           if secure else []),
    }
    grid: Yaml = {
        "image": IMAGE, "pull_policy": "never",
        "command": ["fedv2g", "grid", "serve", "--host", "0.0.0.0", "--port", str(GRID_PORT),
                    "--solver", "${FEDV2G_SOLVER:-sweep}", "--secret-file", f"{DATA}/grid/grid.secret",
                    *(["--tls-cert", f"{DATA}/grid/grid.pem", "--tls-key", f"{DATA}/grid/grid.key"] if secure else []),
                    "--run-config", run, "--restart-marker", GRID_RESTART_MARKER],
        # A grid that dies is started again in its own container, whose files outlive the process:
        # it finds the marker and serves as a resumed run's grid, where the EVs replay their round.
        "restart": "on-failure",
        "volumes": [f"grid-secret:{DATA}/grid:ro", PRICES_MOUNT],
        "expose": [str(GRID_PORT)],
        "depends_on": completed,
    }
    link_tls = (["--ssl-certfile", f"{DATA}/superlink/superlink.pem", "--ssl-keyfile",
                 f"{DATA}/superlink/superlink.key", "--ssl-ca-certfile", ca_file, "--enable-supernode-auth"]
                if secure else ["--insecure"])
    out: dict[str, Yaml] = {
        "credentials": credentials,
        "grid": grid,
        # `--isolation process`: the SuperLink does not start ServerApps itself; the serverapp
        # service's SuperExec takes each run from its Runtime API and runs the ServerApp there.
        "superlink": {
            "image": IMAGE, "pull_policy": "never",
            "command": ["flower-superlink", *link_tls, "--disable-runtime-dependency-installation",
                        "--isolation", "process", "--host", "0.0.0.0", "--port", str(LINK_PORT)],
            "environment": {"FLWR_HOME": f"{DATA}/flwr"},
            "volumes": [f"superlink-tls:{DATA}/superlink:ro", *ca_mount] if secure else [],
            "expose": [str(LINK_PORT)],
            "depends_on": completed,
        },
    }
    link_client_env = {"FEDV2G_SUPERLINK": f"superlink:{LINK_PORT}", "FEDV2G_ROOT_CERT": ca_file if secure else "",
                       "FLWR_HOME": f"{DATA}/flwr"}
    nodes_ready = {"superlink": {"condition": "service_started"}}
    if secure:
        # One-shot: registers every SuperNode's public key; the SuperLink admits no other node.
        out["register"] = {
            "image": IMAGE, "pull_policy": "never",
            "command": ["bash", f"{APP}/deploy/entrypoint-register.sh", f"{DATA}/keys", str(evs)],
            "environment": link_client_env,
            "volumes": [f"node-keys:{DATA}/keys:ro", *ca_mount],
            "depends_on": {"superlink": {"condition": "service_started"}},
        }
        nodes_ready = {"register": {"condition": "service_completed_successfully"}}
    out["serverapp"] = {
        "image": IMAGE, "pull_policy": "never",
        "command": ["flower-superexec", *tls_to_link, "--runtime-api-address", f"superlink:{LINK_PORT}"],
        "environment": {"FLWR_HOME": f"{DATA}/flwr"},
        "volumes": [OUT_MOUNT, *ca_mount],
        # On the SuperNodes too, so that `docker compose down` (which stops a service before those it
        # depends on) stops the ServerApp first: SuperNodes that stop first deregister, their replies come
        # back as errors, and the ServerApp would record the interrupted round, empty, for a resume to skip.
        "depends_on": {"superlink": {"condition": "service_started"},
                       **{f"supernode-{k}": {"condition": "service_started"} for k in range(evs)}},
    }
    for k in range(evs):
        out[f"supernode-{k}"] = {
            "image": IMAGE, "pull_policy": "never",
            # The ClientAppIo API stays on the container's loopback (flower-supernode's default host):
            # it hands the ClientApp this EV's node config, grid token included.
            "command": ["bash", f"{APP}/deploy/entrypoint-supernode.sh", "flower-supernode", *tls_to_link,
                        *(["--auth-supernode-private-key", f"{DATA}/ev/node.key"] if secure else []),
                        "--superlink", f"superlink:{LINK_PORT}", "--port", str(NODE_PORT)],
            "environment": {
                "FEDV2G_PARTITION_ID": str(k), "FEDV2G_NUM_PARTITIONS": str(evs),
                "FEDV2G_GRID_ADDRESS": f"grid:{GRID_PORT}", "FEDV2G_GRID_TOKEN_FILE": f"{DATA}/ev/grid-token",
                "FEDV2G_GRID_ROOT_CERT": ca_file if secure else "", "FLWR_HOME": f"{DATA}/flwr", **_grpc_client_env(),
            },
            "volumes": [f"ev-{k}:{DATA}/ev", PRICES_MOUNT, *ca_mount],
            "depends_on": {**completed, "grid": {"condition": "service_started"}, **nodes_ready},
            # A SuperNode that dies without saying so (an edge device's power cut) stays online in the
            # SuperLink until its heartbeats' patience runs out (2 x 30 s, Flower's own); started again before
            # that, it is refused (Flower's exit code 305) and exits. Its policy starts it again until the
            # SuperLink takes it back, and its EV takes part again (test_deploy_compose_containers).
            "restart": "on-failure",
        }
    out["run"] = {
        "image": IMAGE, "pull_policy": "never",
        "command": ["bash", f"{APP}/deploy/entrypoint-run.sh", "flwr", "run", APP, "fedv2g",
                    "--run-config", run, "--stream"],
        "environment": link_client_env,
        "volumes": ca_mount,
        "depends_on": {"superlink": {"condition": "service_started"}},
    }
    return out


def volumes(evs: int, secure: bool = True) -> list[str]:
    return (["grid-secret"] + [f"ev-{k}" for k in range(evs)]
            + (["ca", "ca-key", "superlink-tls", "node-keys"] if secure else []))


def loopback_override(evs: int, secure: bool = True) -> str:
    """A compose override that puts every service of the `evs`-EV stack on the host's network, so its
    traffic stays on loopback (a machine whose container networking is slow or absent): the service
    names resolve to 127.0.0.1, and each SuperNode's Runtime API gets a port of its own."""
    out: dict[str, Yaml] = {}
    names = {"grid", "superlink"}  # the services others reach by name
    for name, service in services(evs, secure).items():
        override: dict[str, Yaml] = {"network_mode": "host", "extra_hosts": [f"{n}:127.0.0.1" for n in sorted(names)]}
        if name.startswith("supernode-"):
            command = list(service["command"])  # type: ignore[arg-type]
            command[command.index("--port") + 1] = str(NODE_PORT + int(name.split("-")[1]))
            override["command"] = command
        out[name] = override
    flag = "" if secure else " --insecure"
    header = (f"# Written by `.venv/bin/python deploy/compose.py --num-evs {evs}{flag} --loopback-override FILE`: "
              "host networking.\n")
    return header + _dump({"services": out})


def compose(evs: int, secure: bool = True) -> str:
    if not 1 <= evs <= MAX_EVS:
        raise ValueError(f"--num-evs must be between 1 and {MAX_EVS}, got {evs}")
    doc: dict[str, Yaml] = {"services": services(evs, secure), "volumes": {name: {} for name in volumes(evs, secure)}}
    flag = "" if secure else " --insecure"
    security = ("# TLS and SuperNode authentication on" if secure else
                "# INSECURE: plaintext, and the SuperLink admits any node (--insecure)")
    header = (f"# Written by `.venv/bin/python deploy/compose.py --num-evs {evs}{flag}`: edit that script, not this "
              "file.\n"
              f"{security}\n"
              "# docker compose up   (run-config key K overridden by FEDV2G_K in capitals, e.g.\n"
              "#                      FEDV2G_NUM_SERVER_ROUNDS=5 FEDV2G_EPISODES_PER_ROUND=4 docker compose up)\n")
    return header + _dump(doc)


class _Dumper(yaml.SafeDumper):
    """yaml.SafeDumper that writes a shared node in full each time (no &anchors and *aliases: services()
    reuses its depends_on dicts) and indents a list under its key."""

    def ignore_aliases(self, data: object) -> bool:
        return True

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


def _dump(doc: dict[str, Yaml]) -> str:
    """The document as YAML (keys in the order written; PyYAML quotes each string that would read back as
    another type, e.g. '30'), one line per scalar however long: the run config stays one line."""
    return yaml.dump(doc, Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=1 << 16)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--num-evs", "--evs", dest="evs", type=int, default=int(str(pyproject_run_config()["num-evs"])),
                        help="EVs, one SuperNode each (default: pyproject's num-evs, %(default)s)")
    parser.add_argument("--out", type=Path, default=REPO / "docker-compose.yml", help="compose file to write")
    parser.add_argument("--loopback-override", type=Path, default=None, metavar="FILE",
                        help="also write a compose override putting every service on the host's network "
                        "(docker compose -f OUT -f FILE up): the stack's traffic stays on loopback")
    parser.add_argument("--insecure", action="store_true",
                        help="a stack without TLS and without SuperNode authentication (only on a private network)")
    args = parser.parse_args(argv)
    try:
        text = compose(args.evs, secure=not args.insecure)
    except ValueError as exc:
        parser.error(str(exc))
    args.out.write_text(text)
    print(f"wrote {args.out} for {args.evs} EVs")
    if args.loopback_override:
        args.loopback_override.write_text(loopback_override(args.evs, secure=not args.insecure))
        print(f"wrote {args.loopback_override}: every service on the host's network")
    return 0


if __name__ == "__main__":
    sys.exit(main())
