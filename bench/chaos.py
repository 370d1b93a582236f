"""A seeded fault schedule for a real run: `fedv2g launch --local` supervised on loopback, faults injected
where the grid's clock stands, then every invariant of the run checked (fedv2g.run_check).

    python -m bench.chaos --seed S [--num-evs 6 --num-server-rounds 10 --episodes-per-round 2]
                          [--transparent] [--twin DIR] [--replay report.json] [--only KIND ...] [--out runs/chaos]
    python -m bench.chaos --soak --num-server-rounds 40 [--out runs/soak]

A fault is placed by a round, an episode of it and a slot (the grid's Health: the episode running and
its first slot not yet closed), never by wall time, and lands only where its phase says (else it is
reported as not landed, and counts as nothing). Processes are found in the launcher's tree by their
command lines (the grid has a new pid after each restart). The faults of one schedule:

* `ev-kill` (4 rounds): EV k's `flwr-clientapp` SIGKILLed after the round's first slot closed and
  before its last; the EV's reply is missing from that round and present in the next;
* `grid-kill-mid`, `grid-kill-between` (after an episode's last slot, before the next one opens) and
  `grid-kill-late` (an EV's ClientApp stopped past its slot deadline and continued: once the grid logs
  that EV late, before it has caught up); the launcher restarts the grid, the EVs replay their round;
* `grid-freeze`: the grid SIGSTOPped for 15 s mid-episode (its deadlines do not count the pause);
* `link-freeze-short`, `link-freeze-long` (in two of the EV-kill rounds, another EV): an EV's link to the
  grid frozen mid-episode for 10 s (idle, catches up, its reply present) and 45 s (refused by the live grid
  when it joins again, its reply missing from the round and present in the next), by SIGSTOP of the TCP
  forwarder `fedv2g launch --forward-ev K` puts between that EV and the grid;
* `superlink-kill` and later `serverapp-kill` (in a round after a grid restart of the same launch),
  each after an EV wrote its round state and before the round's checkpoint; the launcher exits 2 and the
  supervisor runs the same command with `--resume`.

`--transparent` keeps only the faults a run must not notice (grid kills mid-episode and between
episodes, the freeze, the SuperLink and ServerApp resumes: no EV misses a deadline, the deadlines being
long), whose run must equal its fault-free twin bit for bit (`--twin`, or `--fault-free` to make one).
`--soak` runs without faults and samples, as each round's file appears, the RSS, open fds and threads
of the grid, SuperLink, SuperExecs, ServerApp, SuperNodes, `flwr run` and the launcher, and the run
folder's disk use (`resources`); `growth` fits RSS over the last half of the rounds (bound: 5 % + 5 MB)
and compares fds and threads at the end with their maximum over rounds 10-15.
The report (last line, and `<out>/chaos-report.json`): the seed, each fault's intended and landed
position, the recovery it is expected to take and what the run's files show it took (`path`: the replies'
tries, missing and idle slots of its round and the next, the grid's late-EV lines, the resumes; `took_path`
counts the faults in phase whose path is theirs; `recovery_over_bound`, those slower than RECOVERY_BOUND_S),
`rounds_completed`, `lost_transitions`,
`doubled_transitions`, the checker's `problems`, `left` (processes of the run alive after it), and the wall
time.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.processes import process_tree, processes_of_folder  # noqa: E402
from common.run_config_text import parse_run_config_text, run_config_text  # noqa: E402
from common.run_spec import RunSpec  # noqa: E402
from fedv2g.loopback_launcher import command_line  # noqa: E402
from fedv2g.run_check import KILLED_PARENT, check_run, file_sha256, read_rounds  # noqa: E402
from grid.service_config import GridServiceConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SLOTS = GridServiceConfig.model_fields["slots_per_episode"].default  # a launch's grid: one day per episode
RESUMED = ("superlink-kill", "serverapp-kill")  # faults that end the launch: the supervisor resumes it
FREEZE_S = 15.0
# An EV's link to the grid frozen (its forwarder SIGSTOPped): shorter than the keepalive's 20 s, the EV is
# idle for the slots that closed without it and catches up; longer, it takes the grid as gone, joins again
# when the link thaws and is refused by the live grid, so its reply is missing from that round.
LINK_FREEZE_S = {"link-freeze-short": 10.0, "link-freeze-long": 45.0}
# How long a recovery may take (docs/reliability.md): a killed grid answers again (the launcher restarts it
# 1 s after its death; its start is a Python process on a loaded machine), and a launch whose SuperLink or
# ServerApp died has exited for its resume (`flwr ls` and the stop: 1-30 s on a loaded machine).
RECOVERY_BOUND_S = {"grid-kill-mid": 30.0, "grid-kill-between": 30.0, "grid-kill-late": 30.0,
                    "superlink-kill": 90.0, "serverapp-kill": 90.0}
# What the launcher's error says when the SuperLink or the ServerApp died (fedv2g.loopback_launcher), by the pid.
LAUNCHER_SAYS = {"superlink-kill": "flower-superlink was killed by SIGKILL (pid {pid}) during the run",
                 "serverapp-kill": "the ServerApp (flwr-serverapp, pid {pid}) ended but the SuperLink has the run"}
# Exceptions a fault is expected to print: a ClientApp or ServerApp whose peer died.
EXPECTED_TRACEBACKS = (r"grpc|GridUnavailable|StatusCode|Connection|EOF|BrokenPipe|socket closed|"
                       r"RpcError|UNAVAILABLE|KeyboardInterrupt|SystemExit")


# What the ClientApp of an EV whose link froze past the keepalive prints: the live grid's refusal of the
# slots it had already submitted when it joins again (the fault's path).
REFUSED_REPLAY = r"GridServiceError: grid service refused slot \d+ of episode \d+: ALREADY_EXISTS"


def expected_tracebacks(plan: Plan) -> list[str]:
    kinds = {f.kind for f in plan.faults}
    return ([EXPECTED_TRACEBACKS] + ([REFUSED_REPLAY] if "link-freeze-long" in kinds else [])
            + ([KILLED_PARENT] if "superlink-kill" in kinds else []))


@dataclass
class Fault:
    kind: str
    round: int
    episode: int  # the episode of the round (0-based within it)
    slot: int
    ev: int = -1
    landed: dict[str, Any] | None = None  # where it landed: (episode, slot) and what it found
    recovery: str = ""
    recovery_s: float | None = None

    def position(self, episodes: int) -> tuple[int, int]:
        return self.round * episodes + self.episode, self.slot


@dataclass
class Plan:
    seed: int
    evs: int
    rounds: int
    episodes: int
    transparent: bool
    faults: list[Fault] = field(default_factory=list)


def schedule(seed: int, evs: int, rounds: int, episodes: int, transparent: bool = False) -> Plan:
    """The seed's faults. Rounds 1.. are shuffled: four for EV kills, the rest (a < b < ...) hold the
    SuperLink kill in a, then the grid faults, and the ServerApp kill in the round of the last grid kill
    (after it), so that the ServerApp dies after a grid restart of the launch the SuperLink's resume began."""
    rng = random.Random(seed)
    order = list(range(1, rounds))
    rng.shuffle(order)
    plan = Plan(seed, evs, rounds, episodes, transparent)
    grid_kinds = ["grid-kill-mid", "grid-kill-between", "grid-freeze"] + ([] if transparent else ["grid-kill-late"])
    ev_rounds = [] if transparent else order[:4]
    rest = sorted(order[len(ev_rounds):])
    if len(rest) < len(grid_kinds) + 1:
        raise ValueError(f"{rounds} rounds hold too few faults: at least {len(ev_rounds) + len(grid_kinds) + 2}")
    for rnd in ev_rounds:  # the EV killed in a round is not the one killed in the round before or after
        taken = {f.ev for f in plan.faults if abs(f.round - rnd) == 1}
        plan.faults.append(Fault("ev-kill", rnd, rng.randrange(episodes), rng.randrange(1, SLOTS - 8),
                                 rng.choice([k for k in range(evs) if k not in taken])))
    linked: list[int] = []  # two EVs, each frozen in a round where another EV is killed
    for kind, killed in zip(LINK_FREEZE_S if ev_rounds else (), plan.faults, strict=False):
        linked.append(rng.choice([k for k in range(evs) if k != killed.ev and k not in linked]))
        plan.faults.append(Fault(kind, killed.round, rng.randrange(episodes), rng.randrange(1, SLOTS - 8),
                                 linked[-1]))
    plan.faults.append(Fault("superlink-kill", rest[0], episodes - 1, SLOTS))
    rng.shuffle(grid_kinds)
    grid_rounds = rest[1:1 + len(grid_kinds)]
    for kind, rnd in zip(grid_kinds, grid_rounds, strict=True):
        # between two episodes, and the late EV's (whose catch-up must fall while the others are in the round:
        # in its last episode they could finish and reply meanwhile), in one of the round's first episodes
        early = kind in ("grid-kill-between", "grid-kill-late")
        episode = rng.randrange(episodes - 1) if early else rng.randrange(episodes)
        # mid-episode faults well before the episode's end: its slots pass in milliseconds between two polls
        slot = SLOTS if kind == "grid-kill-between" else rng.randrange(3, SLOTS - 8)
        plan.faults.append(Fault(kind, rnd, episode, slot, rng.randrange(evs) if kind == "grid-kill-late" else -1))
    last_kill = max(r for k, r in zip(grid_kinds, grid_rounds, strict=True) if k != "grid-freeze")
    plan.faults.append(Fault("serverapp-kill", last_kill, episodes - 1, SLOTS))
    plan.faults.sort(key=lambda f: (f.position(episodes), f.kind == "serverapp-kill"))
    return plan


def only(plan: Plan, kinds: list[str]) -> Plan:
    """The plan's faults of these kinds (the smallest run that shows one of them)."""
    unknown = sorted(set(kinds) - {f.kind for f in plan.faults})
    if unknown:
        raise ValueError(f"--only {', '.join(unknown)}: not in this plan's faults")
    return Plan(plan.seed, plan.evs, plan.rounds, plan.episodes, plan.transparent,
                [f for f in plan.faults if f.kind in kinds])


def replayed(report: dict[str, Any]) -> Plan:
    """The plan a report records, to inject the same faults again."""
    faults = [Fault(**{k: v for k, v in f.items() if k in ("kind", "round", "episode", "slot", "ev")})
              for f in report["faults"]]
    return Plan(report["seed"], report["evs"], report["rounds"], report["episodes"], report["transparent"], faults)


class Run:
    """One supervised `fedv2g launch --local` and the processes of its tree."""

    def __init__(self, out: Path, plan: Plan, settings: str) -> None:
        self.out, self.plan, self.settings = out, plan, settings
        self.proc: subprocess.Popen | None = None
        self.stub: Any = None
        self.channel: Any = None
        self.port = 0

    def start(self, resume: bool) -> None:
        cmd = [sys.executable, "-m", "fedv2g", "launch", "--local", "--num-evs", str(self.plan.evs),
               "--num-server-rounds", str(self.plan.rounds), "--episodes-per-round", str(self.plan.episodes),
               "--seed", str(self.plan.seed),
               "--run-config", self.settings, "--out", str(self.out), *(["--resume"] if resume else []),
               *(a for k in sorted({f.ev for f in self.plan.faults if f.kind in LINK_FREEZE_S})
                 for a in ("--forward-ev", str(k)))]
        self.log = self.out.parent / f"{self.out.name}-launcher.log"
        self.log_from = self.log.stat().st_size if self.log.exists() else 0  # this launch's output starts here
        with self.log.open("a") as log:
            self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, text=True)
        self.port = 0
        self.thaw: list[tuple[float, int, Fault]] = []  # frozen forwarders: (when to continue, pid, fault)
        self.restarting: list[tuple[Fault, int, float]] = []  # killed grids: (fault, dead pid, when killed)

    def launcher_error(self) -> str:
        """The last error line of the latest launch's output ("fedv2g launch: error: ...")."""
        with self.log.open("rb") as f:
            f.seek(self.log_from)
            lines = f.read().decode(errors="replace").splitlines()
        return next((line for line in reversed(lines) if line.startswith("fedv2g launch: error:")), "")

    def processes(self, needle: str) -> list[int]:
        assert self.proc is not None
        return [pid for pid in process_tree([self.proc.pid]) if needle in command_line(pid)]

    def grid_pid(self) -> int | None:
        found = self.processes(" grid serve ")
        return found[0] if found else None

    def health(self) -> tuple[int, int] | None:
        import grpc

        from common.proto import grid_pb2 as pb
        from common.proto import grid_pb2_grpc as pb_grpc

        if not self.port:
            pid = self.grid_pid()
            match = re.search(r"--port (\d+)", command_line(pid)) if pid else None
            if not match:
                return None
            self.port = int(match[1])
            self.channel = grpc.insecure_channel(f"127.0.0.1:{self.port}")
            self.stub = pb_grpc.GridStub(self.channel)
        try:
            h = self.stub.Health(pb.HealthRequest(), timeout=1)
        except grpc.RpcError:
            # a new channel next time: a channel that failed waits out gRPC's reconnect backoff
            self.channel.close()
            self.port = 0
            return None
        return int(h.episode), int(h.slot)

    def check_restarts(self) -> None:
        """Each killed grid's recovery time, once the launcher's new grid answers."""
        for due in list(self.restarting):
            fault, pid, killed_at = due
            new = self.grid_pid()
            if new not in (None, pid) and self.health() is not None:
                fault.recovery_s = round(time.monotonic() - killed_at, 1)
                self.restarting.remove(due)

    def forwarder_of(self, ev: int) -> int | None:
        """EV `ev`'s forwarder: the one listening on the port of its SuperNode's grid address."""
        nodes = [command_line(pid) for pid in self.processes("flower-supernode")
                 if f"partition-id={ev} " in command_line(pid)]
        port = re.search(r'grid-address="127\.0\.0\.1:(\d+)"', nodes[0]) if nodes else None
        mine = self.processes(f"common.tcp_forward --port {port[1]} ") if port else []
        return mine[0] if mine else None

    def clientapp_of(self, ev: int) -> int | None:
        nodes = [pid for pid in self.processes("flower-supernode") if f"partition-id={ev} " in command_line(pid)]
        if not nodes:
            return None
        tree = process_tree(nodes)
        apps = [pid for pid in tree if "flwr-clientapp" in command_line(pid)]
        return apps[0] if apps else None


def round_state_written(out: Path, rnd: int) -> bool:
    return any((out / "ev-state").glob(f"ev-*/round-{rnd:03d}.pt"))


def supervise(plan: Plan, out: Path, *, settings: str) -> dict[str, Any]:
    """Run the plan's launch to its end, injecting each fault where it is placed; the report."""
    out.mkdir(parents=True, exist_ok=True)
    run = Run(out / "run", plan, settings)
    seen: dict[str, str] = {}
    t0 = time.monotonic()
    pending = list(plan.faults)
    launches = 0
    samples: list[dict[str, Any]] = []
    run.start(resume=False)
    while True:
        launches += 1
        while run.proc is not None and run.proc.poll() is None:
            for path in sorted((run.out / "server").glob("round-*.json")):
                if path.name not in seen:
                    seen[path.name] = file_sha256(path)
                    samples.append({"round": int(path.stem.split("-")[1]), "t_s": round(time.monotonic() - t0, 1),
                                    **resources(run)})
            run.check_restarts()
            for due in [t for t in run.thaw if t[0] <= time.monotonic()]:
                run.thaw.remove(due)
                os.kill(due[1], signal.SIGCONT)
                due[2].landed = {**(due[2].landed or {}), "thawed_after": run.health()}
            if pending:
                _try_fault(run, pending, plan, t0)
            time.sleep(0.005 if pending and pending[0].kind not in RESUMED else 0.02)  # slots pass in milliseconds
        code = run.proc.returncode if run.proc is not None else None
        if code == 0:
            break
        if code == 2 and launches < 6 and not (run.out / "server" / f"round-{plan.rounds - 1:03d}.json").exists():
            for f in (f for f in plan.faults if f.kind in RESUMED):
                if f.landed is not None and not f.recovery:
                    f.recovery, f.landed["relaunched_s"] = "resume", round(time.monotonic() - t0, 1)
                    f.landed["launcher_error"] = run.launcher_error()
                    f.recovery_s = round(f.landed["relaunched_s"] - f.landed["at_s"], 1)
            run.start(resume=True)
            continue
        raise RuntimeError(f"the launch exited {code}; its output: {out / 'run-launcher.log'}")
    wall = time.monotonic() - t0
    rounds = read_rounds(run.out / "server")
    grid_log = (run.out / "logs" / "grid.log").read_text(errors="replace")
    for f in plan.faults:
        if f.landed is not None:
            f.landed["path"] = took(f, rounds, grid_log, plan)
    found = check_run(run.out, seen=seen, allow_traceback=expected_tracebacks(plan))
    # replies the ServerApp got as errors (a killed or refused EV's, or one Flower's transfer lost)
    flwr_log = (run.out / "logs" / "flwr-run.log").read_text(errors="replace")
    reply_errors = [line[:300] for line in flwr_log.splitlines() if "replied with an error" in line]
    left = processes_of_folder(run.out)
    return {"seed": plan.seed, "evs": plan.evs, "rounds": plan.rounds, "episodes": plan.episodes,
            "transparent": plan.transparent, "faults": [asdict(f) for f in plan.faults],
            "landed": sum(f.landed is not None and f.landed.get("in_phase", False) for f in plan.faults),
            "recovery_over_bound": [f.kind for f in plan.faults
                                    if f.recovery_s is not None and f.recovery_s > RECOVERY_BOUND_S[f.kind]],
            "took_path": sum(f.landed is not None and f.landed.get("in_phase", False) and f.landed["path"]["ok"]
                             for f in plan.faults),
            "launches": launches, "wall_s": round(wall, 1), **found.as_dict(), "reply_errors": reply_errors,
            "left": left,
            "resources": samples, "growth": growth(samples)}


def took(fault: Fault, rounds: dict[int, dict[str, Any]], grid_log: str, plan: Plan) -> dict[str, Any]:
    """What the run's files show of the fault's recovery, and whether it is the path the fault expects:
    a missing reply (EV kill, long link freeze) is back in the next round; a grid kill's round is replayed by
    every EV (tries > 1); a short link freeze leaves its EV's reply with idle slots and a late-EV line of the
    grid; the grid freeze costs no EV a slot; a resumed round holds every reply."""
    def replies(rnd: int) -> dict[int, dict[str, Any]]:
        return {int(r["ev"]): r for r in rounds.get(rnd, {}).get("replies", [])}

    # the EV's reply is back in the next round in which no other fault takes it out
    out = {f.round for f in plan.faults if f.ev == fault.ev and f.kind in ("ev-kill", "link-freeze-long")}
    back_in = next((r for r in range(fault.round + 1, plan.rounds) if r not in out), None)
    this, after = replies(fault.round), replies(back_in) if back_in is not None else {}
    back = back_in is None or fault.ev in after
    found: dict[str, Any] = {"replied": sorted(this), "tries": sorted({r["tries"] for r in this.values()}),
                             "idle": {ev: sum(r["idle"]) for ev, r in this.items() if sum(r["idle"])}}
    episodes = range(fault.round * plan.episodes, (fault.round + 1) * plan.episodes)
    if fault.kind in ("ev-kill", "link-freeze-long"):
        found["back_next_round"] = back
        ok = fault.ev not in this and back
    elif fault.kind == "link-freeze-short":
        late = (rf"EV 'ev-{fault.ev}' is late: slots \d+-\d+ of episode {e} " for e in episodes)
        found["late_lines"] = sum(bool(re.search(pattern, grid_log)) for pattern in late)
        ok = fault.ev in this and found["idle"].get(fault.ev, 0) > 0 and found["late_lines"] > 0
    elif fault.kind.startswith("grid-kill"):
        # the round run again from its start: every EV's reply says so (tries), or, where a resume later in the
        # round ran it once more (fresh ClientApps: tries 1), the grid closed the round's first episode again
        found["round_started_again"] = any(
            when > (fault.landed or {}).get("at_unix", float("inf")) for when in episode_closed(grid_log, episodes[0]))
        ok = len(this) == plan.evs and (min(r["tries"] for r in this.values()) > 1 or found["round_started_again"])
    elif fault.kind == "grid-freeze":
        ok = len(this) == plan.evs and not found["idle"]
    else:  # the SuperLink's or the ServerApp's death: the launcher named it, resumed, the round once with every reply
        landed = fault.landed or {}
        found["launcher_named_it"] = LAUNCHER_SAYS[fault.kind].format(pid=landed.get("pid")) in landed.get(
            "launcher_error", "")
        ok = len(this) == plan.evs and "relaunched_s" in landed and found["launcher_named_it"]
    return {"expected": fault.recovery, "found": found, "ok": bool(ok)}


def episode_closed(grid_log: str, episode: int) -> list[float]:
    """When (Unix time, the log's local clock) the grid logged each closing of `episode`."""
    import datetime as dt

    line = re.compile(rf"^(\S+ \S+) fedv2g\.grid episode {episode}: \d+ EVs, \d+ slots in ", re.M)
    return [dt.datetime.strptime(m[1], "%Y-%m-%d %H:%M:%S,%f").timestamp() for m in line.finditer(grid_log)]


# The long-lived processes of a launch by what their command line holds; a kind may have several (SuperNodes).
KINDS = {"grid": " grid serve ", "superlink": "flower-superlink", "superexec": "flower-superexec",
         "serverapp": "flwr-serverapp", "supernode": "flower-supernode", "flwr-run": " run ",
         "launcher": "fedv2g launch"}


def resources(run: Run) -> dict[str, Any]:
    """Each kind's RSS (MB), open fds and threads, summed over its processes, and the run folder's disk use."""
    assert run.proc is not None
    found: dict[str, dict[str, float]] = {}
    for pid in process_tree([run.proc.pid]):
        cmd = command_line(pid)
        kind = next((k for k, needle in KINDS.items() if needle in cmd), None)
        if kind is None:
            continue
        try:
            status = Path(f"/proc/{pid}/status").read_text()
            fds = len(os.listdir(f"/proc/{pid}/fd"))
        except OSError:
            continue
        rss = int(re.search(r"VmRSS:\s+(\d+)", status)[1]) / 1024 if "VmRSS" in status else 0.0
        threads = int(re.search(r"Threads:\s+(\d+)", status)[1])
        mine = found.setdefault(kind, {"rss_mb": 0.0, "fds": 0, "threads": 0})
        mine["rss_mb"] += rss
        mine["fds"] += fds
        mine["threads"] += threads
    disk = sum(f.stat().st_size for f in run.out.rglob("*") if f.is_file()) / 2**20
    return {"processes": found, "disk_mb": round(disk, 1)}


def growth(samples: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per kind and resource: RSS's rise over the last half of the rounds by a least-squares line, as a fraction
    of its value there (the soak's bound: 5 % + 5 MB), and fds' and threads' last value over their maximum in
    rounds 10-15 (or the first third where the run is shorter) less 1 (at most 0)."""
    import numpy as np

    out: dict[str, dict[str, float]] = {}
    if len(samples) < 4:
        return out
    half = samples[len(samples) // 2:]
    early = [s for s in samples if 10 <= s["round"] <= 15] or samples[: max(1, len(samples) // 3)]
    kinds = set.intersection(*(set(s["processes"]) for s in samples))
    for kind in sorted(kinds):
        rss = np.array([s["processes"][kind]["rss_mb"] for s in half])
        slope = np.polyfit(np.arange(len(rss)), rss, 1)[0] if len(rss) > 1 else 0.0
        rise = float(slope * (len(rss) - 1))
        out[kind] = {"rss_rise_mb": round(rise, 2), "rss_growth": round(rise / max(float(rss[0]), 1e-9), 4),
                     "rss_within_bound": bool(rise < 0.05 * float(rss[0]) + 5.0)}
        for name in ("fds", "threads"):
            top = max(s["processes"][kind][name] for s in early)
            out[kind][f"{name}_growth"] = round(samples[-1]["processes"][kind][name] / max(top, 1) - 1.0, 4)
    return out


POSITIONAL = ("ev-kill", "grid-kill-mid", "grid-freeze", "link-freeze-short", "link-freeze-long")


def in_phase_at(fault: Fault, episode: int, slot: int, plan: Plan) -> bool:
    """Whether a fault of the POSITIONAL kinds, injected where the grid's Health said (`episode`, `slot`: the
    episode running, its open slot), is in its phase: an EV kill after the round's first slot closed and
    before its last (its reply then cannot be in), the others mid-episode (a slot closed, two still open)."""
    if fault.kind == "ev-kill":
        first, last = fault.round * plan.episodes, (fault.round + 1) * plan.episodes - 1
        return (first, 1) <= (episode, slot) < (last, SLOTS)
    return 1 <= slot <= SLOTS - 2


def _try_fault(run: Run, pending: list[Fault], plan: Plan, t0: float) -> None:
    fault = pending[0]
    e = plan.episodes
    if fault.kind in RESUMED:
        if not round_state_written(run.out, fault.round):
            return
        if fault.kind == "serverapp-kill" and not any(
                f.kind.startswith("grid-kill") and f.round == fault.round and f.recovery for f in plan.faults):
            return
        needle = "flower-superlink" if fault.kind == "superlink-kill" else "flwr-serverapp"
        victims = run.processes(needle)
        if not victims:
            return
        in_phase = not (run.out / "server" / f"round-{fault.round:03d}.json").exists()
        os.kill(victims[0], signal.SIGKILL)
        fault.landed = {"in_phase": in_phase, "at_s": round(time.monotonic() - t0, 1), "pid": victims[0]}
        pending.pop(0)
        return
    where = run.health()
    if where is None:
        return
    episode, slot = where
    target = fault.position(e)
    first, last = fault.round * e, fault.round * e + e - 1
    if episode > last:  # its round went by (a fault before it held the supervisor): it lands nowhere
        fault.landed = {"in_phase": False, "why": f"the grid was at episode {episode} slot {slot}, past the round"}
        pending.pop(0)
        return
    if (episode, slot) < target or episode < first:
        return
    if fault.kind == "ev-kill":
        pid = run.clientapp_of(fault.ev)
        if pid is None:
            return
        os.kill(pid, signal.SIGKILL)
        after = run.health() or where
        in_phase = in_phase_at(fault, episode, slot, plan)
        fault.landed = {"episode": episode, "slot": slot, "after": after, "in_phase": in_phase,
                        "at_s": round(time.monotonic() - t0, 1)}
        fault.recovery = "reply next round"
    elif fault.kind == "grid-kill-between":
        if slot != SLOTS:
            if episode > target[0]:  # passed its window: try the next episode end of the round
                fault.episode = min(fault.episode + 1, e - 1)
            return
        _kill_grid(run, fault, episode, slot, t0, in_phase=True)
    elif fault.kind == "grid-kill-mid":
        _kill_grid(run, fault, episode, slot, t0, in_phase=in_phase_at(fault, episode, slot, plan))
    elif fault.kind == "grid-freeze":
        pid = run.grid_pid()
        if pid is None:
            return
        os.kill(pid, signal.SIGSTOP)
        time.sleep(FREEZE_S)
        os.kill(pid, signal.SIGCONT)
        fault.landed = {"episode": episode, "slot": slot, "in_phase": in_phase_at(fault, episode, slot, plan),
                        "frozen_s": FREEZE_S,
                        "at_s": round(time.monotonic() - t0 - FREEZE_S, 1)}
        fault.recovery = "the grid's deadlines do not count the pause"
    elif fault.kind in LINK_FREEZE_S:
        pid = run.forwarder_of(fault.ev)
        if pid is None:
            return
        os.kill(pid, signal.SIGSTOP)
        run.thaw.append((time.monotonic() + LINK_FREEZE_S[fault.kind], pid, fault))
        fault.landed = {"episode": episode, "slot": slot, "in_phase": in_phase_at(fault, episode, slot, plan),
                        "frozen_s": LINK_FREEZE_S[fault.kind], "at_s": round(time.monotonic() - t0, 1)}
        fault.recovery = "catch-up" if fault.kind == "link-freeze-short" else "refusal, reply next round"
    elif fault.kind == "grid-kill-late" and not _make_late_then_kill(run, fault, t0):
        return
    pending.pop(0)


def _kill_grid(run: Run, fault: Fault, episode: int, slot: int, t0: float, *, in_phase: bool) -> None:
    pid = run.grid_pid()
    if pid is None:
        return
    os.kill(pid, signal.SIGKILL)
    killed_at = time.monotonic()
    fault.landed = {"episode": episode, "slot": slot, "in_phase": in_phase, "pid": pid,
                    "at_s": round(killed_at - t0, 1), "at_unix": round(time.time(), 3)}
    fault.recovery = "replay"
    run.port = 0
    run.restarting.append((fault, pid, killed_at))  # the launcher's restart: timed as the run goes on


def _make_late_then_kill(run: Run, fault: Fault, t0: float) -> bool:
    """Stop EV `fault.ev`'s ClientApp until a slot has closed without it (past a slot deadline, and the grid
    two slots on: the first may have held its submission), continue it, and kill the grid once it logs the
    EV late, as the EV catches up; in phase while the others are still in the round (had they finished it,
    the EV would replay it alone). False where the ClientApp is not there yet."""
    pid = run.clientapp_of(fault.ev)
    if pid is None:
        return False
    log = run.out / "logs" / "grid.log"
    start = log.stat().st_size
    os.kill(pid, signal.SIGSTOP)
    stopped = time.monotonic()
    # where the grid stands once the EV can no longer submit: two slots on, one has closed without it
    stopped_at = run.health() or (-1, -1)
    limit = stopped + RunSpec.from_text(run.settings).slot_deadline_s + 30.0
    while time.monotonic() < limit:
        where = run.health()
        if where is not None and stopped_at[0] >= 0 and (where[0] > stopped_at[0] or where[1] >= stopped_at[1] + 2):
            break
        time.sleep(0.005)
    os.kill(pid, signal.SIGCONT)
    stopped_s = round(time.monotonic() - stopped, 1)
    late = re.compile(rf"EV 'ev-{fault.ev}' is late: slots (\d+)-(\d+) of episode (\d+) closed without it")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        with log.open("rb") as f:
            f.seek(start)
            match = late.search(f.read().decode(errors="replace"))
        if match:
            where = run.health()
            episode, last = int(match[3]), (fault.round + 1) * run.plan.episodes - 1
            # in phase while the others are still in the round (its last episode not yet over); else no kill:
            # the EV would replay the round alone on the new grid, waiting for a fleet that has gone on
            if where is None or not (episode <= where[0] and where < (last, SLOTS)):
                fault.landed = {"in_phase": False, "why": f"the others had finished the round: the grid at {where}",
                                "late_slots": [int(match[1]), int(match[2])],
                                "stopped_s": round(time.monotonic() - stopped, 1)}
                return True
            _kill_grid(run, fault, *where, t0, in_phase=True)
            fault.landed = {**(fault.landed or {}), "late_slots": [int(match[1]), int(match[2])],
                            "late_episode": episode, "stopped_s": stopped_s}
            return True
        time.sleep(0.005)
    fault.landed = {"in_phase": False, "why": "the grid never logged the EV late", "stopped_s": stopped_s}
    return True


def recheck(path: Path, twin: Path | None) -> int:
    """A report's verdicts again from its run's folder (`<report's folder>/run`), written back into it."""
    report = json.loads(path.read_text())
    plan = replayed(report)
    run = path.parent / "run"
    rounds = read_rounds(run / "server")
    grid_log = (run / "logs" / "grid.log").read_text(errors="replace")
    for f, recorded in zip(plan.faults, report["faults"], strict=True):
        f.landed, f.recovery, f.recovery_s = recorded["landed"], recorded["recovery"], recorded["recovery_s"]
        if f.landed is not None and f.kind in POSITIONAL and "episode" in f.landed:  # this code's phase rule
            f.landed["in_phase"] = in_phase_at(f, f.landed["episode"], f.landed["slot"], plan)
        if f.landed is not None:
            f.landed["path"] = took(f, rounds, grid_log, plan)
    found = check_run(run, allow_traceback=expected_tracebacks(plan))
    report.update(found.as_dict())
    report["faults"] = [asdict(f) for f in plan.faults]
    report["landed"] = sum(f.landed is not None and f.landed.get("in_phase", False) for f in plan.faults)
    report["took_path"] = sum(f.landed is not None and f.landed.get("in_phase", False) and f.landed["path"]["ok"]
                              for f in plan.faults)
    if twin is not None:
        report["twin_problems"] = [p for p in check_run(run, twin=twin.resolve(),
                                                        allow_traceback=expected_tracebacks(plan)).problems
                                   if "twin" in p]
    path.write_text(json.dumps(report, indent=1))
    print(json.dumps({k: report[k] for k in ("landed", "took_path", "ok", "problems", "rounds_completed")}))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.chaos", description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    # the bench's own plan (a short run with room for its faults), not the run spec's defaults
    p.add_argument("--num-evs", "--evs", dest="evs", type=int, default=6, help="EVs (default 6)")
    p.add_argument("--num-server-rounds", "--rounds", dest="rounds", type=int, default=10, help="rounds (default 10)")
    p.add_argument("--episodes-per-round", "--episodes", dest="episodes", type=int, default=2,
                   help="episodes per round (default 2)")
    p.add_argument("--transparent", action="store_true", help="only the faults a run must not notice")
    p.add_argument("--fault-free", action="store_true", help="no fault: the twin of a transparent run")
    p.add_argument("--soak", action="store_true",
                   help="no fault, every round's resources sampled (use --num-server-rounds 40)")
    p.add_argument("--twin", type=Path, help="a fault-free run's folder (its `run`), to compare bit for bit")
    p.add_argument("--replay", type=Path, help="a report whose faults to inject again")
    p.add_argument("--only", nargs="+", default=None, metavar="KIND",
                   help="inject only the plan's faults of these kinds (e.g. link-freeze-short)")
    p.add_argument("--run-config", default="", metavar="TEXT",
                   help="run settings over the bench's, in `flwr run --run-config` syntax (e.g. the suite's small run)")
    p.add_argument("--out", type=Path, default=Path("runs/chaos"))
    p.add_argument("--recheck", type=Path, metavar="REPORT",
                   help="read a finished run's report and folder again: each fault's phase (by where it landed, as the "
                   "run recorded it), its path and the checker's findings, by this code")
    args = p.parse_args(argv)
    if args.recheck:
        return recheck(args.recheck, args.twin)
    if args.replay:
        plan = replayed(json.loads(args.replay.read_text()))
    elif args.fault_free or args.soak:
        plan = Plan(args.seed, args.evs, args.rounds, args.episodes, args.transparent)
    else:
        plan = schedule(args.seed, args.evs, args.rounds, args.episodes, args.transparent)
    if args.only:
        plan = only(plan, args.only)
    # long deadlines where no EV may miss one (a transparent run, its twin); the defaults otherwise
    deadlines = ("slot-deadline-s=60 first-slot-deadline-s=600"
                 if plan.transparent or args.fault_free or args.soak else "")
    settings = run_config_text({**parse_run_config_text(deadlines), **parse_run_config_text(args.run_config)})
    out = args.out.resolve()
    if (out / "run").exists():
        raise SystemExit(f"{out / 'run'} holds a run: choose another --out")
    report = supervise(plan, out, settings=settings)
    if args.twin:
        twin = check_run(out / "run", twin=args.twin.resolve(), allow_traceback=expected_tracebacks(plan))
        report["twin_problems"] = [p for p in twin.problems if "twin" in p]
    (out / "chaos-report.json").write_text(json.dumps(report, indent=1))
    print(json.dumps(report))
    passed = (report["ok"] and not report.get("twin_problems") and not report["left"]
              and not report["recovery_over_bound"] and report["landed"] == report["took_path"] == len(plan.faults))
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
