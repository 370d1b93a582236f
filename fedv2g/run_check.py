"""The invariants of a finished distributed run, read from its folders: not only that it completed, but
that nothing was lost, doubled or rewritten on the way.

    python -m fedv2g.run_check OUT [--twin OUT2] [--seen seen.json] [--allow-traceback PATTERN ...]

OUT is a `fedv2g launch` folder: `server/` (the ServerApp's round files, global models and metrics.csv),
`ev-state/ev-K/` (each EV's round state files) and `logs/` (one log per process). The checks:

* **rounds**: round-000 .. round-(R-1).json and their global models, each once; metrics.csv holds each
  (round, EV, episode) of the round files' replies once and nothing else; `--seen` (a supervisor's record
  of each round file's sha256 when it first appeared) finds a round file rewritten;
* **chain**: each round starts from the global model the round before made (`started-from-sha256`),
  each global model file holds the model its round file names, every checkpoint and EV state loads, and
  the final global model is finite;
* **transitions**: per EV, its replay buffer grows from one reply to its next by exactly the slots the
  grid counted for it in the replied round (one transition a counted slot, n-step 1, up to the buffer's
  capacity; a round the EV did not reply to is dropped with its transitions, as the EV drops it, unless
  the EV finished it and only its reply was lost on the way (Flower's transfer): then its state went on
  from that round, whose counted slots, the grid's count less the other replies', are in the next reply,
  and the round is listed in `lost_replies`), and its gradient updates by the gradient steps times the
  episodes that ended with enough transitions to learn; what is missing is counted `lost_transitions`,
  what is over `doubled_transitions`;
* **idle**: per episode of a round every EV replied to, the idle slots summed over the replies equal the
  grid's own count (its log line "episode E: ... D idle EV-slots of F"; the last such line of an episode,
  which a replayed episode logs again), and never exceed it in the other rounds;
* **twin** (`--twin`, a fault-free run of the same settings): every round's global model and every reply's
  rewards equal the twin's, bit for bit, as a run whose faults are all transparent must (a twin's rounds past
  the run's last are not compared: a longer run of the same settings is a twin of its first rounds);
* **logs**: no Traceback in any log but those `--allow-traceback` patterns name.

The report (`check_run`, also printed as JSON): `ok`, each `problem` in words, `rounds_completed`,
`lost_transitions`, `doubled_transitions`, `lost_replies`.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import re
import sys
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.files import numbered_files
from common.run_spec import RUN_CONFIG_FILE, RunSpec
from common.saved_run_config import saved_spec

EPISODE_LINE = re.compile(r"episode (\d+): (\d+) EVs, (\d+) slots in [\d.]+ s, (\d+) idle EV-slots of (\d+)")


@dataclass
class RunCheck:
    """What check_run found: `problems` empty means every invariant holds."""

    problems: list[str] = field(default_factory=list)
    rounds_completed: int = 0
    lost_transitions: int = 0
    doubled_transitions: int = 0
    lost_replies: list[list[int]] = field(default_factory=list)  # [round, EV]: finished, its reply lost on the way

    @property
    def ok(self) -> bool:
        return not self.problems

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, **asdict(self)}


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def read_rounds(server: Path) -> dict[int, dict[str, Any]]:
    """The round files of a ServerApp folder by round number."""
    return {rnd: json.loads(path.read_text()) for rnd, path in numbered_files(server, "round-*.json")}


def check_run(out: Path, *, twin: Path | None = None, seen: Mapping[str, str] | None = None,
              allow_traceback: Sequence[str] = ()) -> RunCheck:
    """Every invariant of the launch folder `out` (module docstring); `seen`: round file name -> its sha256
    when it first appeared; `allow_traceback`: regular expressions of the Tracebacks a fault is expected
    to print (the line after "Traceback" is not what is matched: the exception's own line is)."""
    out = Path(out)
    found = RunCheck()
    server = out / "server"
    cfg = saved_spec(json.loads((server / RUN_CONFIG_FILE).read_text()))
    rounds = read_rounds(server)
    _check_rounds(found, server, cfg, rounds, seen or {})
    _check_chain(found, server, out / "ev-state", rounds)
    logged = grid_episode_idle(out / "logs" / "grid.log")
    _check_transitions(found, cfg, rounds, logged)
    _check_idle(found, cfg, rounds, logged)
    if twin is not None:
        _check_twin(found, rounds, read_rounds(Path(twin) / "server"))
    _check_logs(found, out / "logs", allow_traceback)
    return found


def _check_rounds(found: RunCheck, server: Path, cfg: RunSpec, rounds: Mapping[int, dict[str, Any]],
                  seen: Mapping[str, str]) -> None:
    want = list(range(cfg.num_server_rounds))
    if sorted(rounds) != want:
        found.problems.append(f"round files {sorted(rounds)}, the run has rounds {want}")
    models = [rnd for rnd, _ in numbered_files(server, "global-round-*.npz")]
    if models != sorted(rounds):
        found.problems.append(f"global models of rounds {models}, round files of rounds {sorted(rounds)}")
    found.rounds_completed = len([rnd for rnd in want if rnd in rounds and rnd in models])
    for rnd, record in rounds.items():
        if record.get("round") != rnd:
            found.problems.append(f"round-{rnd:03d}.json says it is round {record.get('round')}")
        evs = [r["ev"] for r in record["replies"]]
        if len(set(evs)) != len(evs):
            found.problems.append(f"round {rnd}: EVs {sorted(evs)} reply more than once")
    for name, sha in seen.items():
        path = server / name
        if path.exists() and file_sha256(path) != sha:
            found.problems.append(f"{name} was rewritten after it was first written")
    expected = Counter((rnd, int(r["ev"]), j) for rnd, record in rounds.items() for r in record["replies"]
                       for j in range(len(r["sum"])))
    with (server / "metrics.csv").open() as f:
        rows = Counter((int(row["round"]), int(row["ev"]), int(row["episode_in_round"])) for row in csv.DictReader(f))
    doubled = sorted(key for key, n in rows.items() if n > 1)
    if doubled:
        found.problems.append(f"metrics.csv holds (round, EV, episode) {doubled[:5]} more than once")
    if set(rows) != set(expected):
        found.problems.append(f"metrics.csv: rows {sorted(set(rows) - set(expected))[:5]} are in no round file, "
                              f"{sorted(set(expected) - set(rows))[:5]} of the round files are missing")


def _check_chain(found: RunCheck, server: Path, states: Path, rounds: Mapping[int, dict[str, Any]]) -> None:
    import torch

    from server.checkpoints import arrays_sha256

    last: dict[str, np.ndarray] | None = None
    for rnd, path in numbered_files(server, "global-round-*.npz"):
        try:
            with np.load(path) as data:
                last = {k: data[k] for k in data.files}
        except Exception as exc:  # noqa: BLE001 - any unreadable checkpoint is the finding
            found.problems.append(f"{path.name} does not load: {exc}")
            last = None
            continue
        if rnd in rounds and arrays_sha256(last or None) != rounds[rnd]["global-sha256"]:
            found.problems.append(f"{path.name} is not the model round-{rnd:03d}.json names")
    for rnd in sorted(rounds):
        if rnd - 1 in rounds and rounds[rnd]["started-from-sha256"] != rounds[rnd - 1]["global-sha256"]:
            found.problems.append(f"round {rnd} started from a model other than the one round {rnd - 1} made")
    if last is not None and not all(np.isfinite(a).all() for a in last.values() if a.dtype.kind == "f"):
        found.problems.append("the final global model holds a non-finite value")
    for path in sorted(states.glob("ev-*/round-*.pt")):
        try:
            torch.load(path, map_location="cpu", weights_only=False)
        except Exception as exc:  # noqa: BLE001 - any unreadable state is the finding
            found.problems.append(f"{path.relative_to(states)} does not load: {exc}")


def _check_transitions(found: RunCheck, cfg: RunSpec, rounds: Mapping[int, dict[str, Any]],
                       logged: Mapping[int, tuple[int, int]]) -> None:
    from client.agents.config import run_agent_config

    if cfg.n_step != 1:
        found.problems.append(f"transitions are checked for n-step 1; this run has n-step {cfg.n_step}")
        return
    agent = run_agent_config(cfg)
    slots, per_round = episode_slots(cfg), cfg.episodes_per_round
    learns_at = max(cfg.learning_starts, agent.batch_size)

    def grown(start: tuple[int, int], idle: Sequence[int]) -> tuple[int, int]:
        replay, updates = start
        for i in idle:
            replay = min(agent.buffer_size, replay + slots - int(i))
            updates += cfg.gradient_steps if replay >= learns_at else 0
        return replay, updates

    def idle_of(ev: int, rnd: int) -> list[int] | None:
        """EV `ev`'s idle slots in a round it did not reply to: the grid's count less the replies' (the grid
        counts every EV of the fleet), or None where the grid logged no line for an episode."""
        out = []
        for j in range(per_round):
            line = logged.get(rnd * per_round + j)
            if line is None:
                return None
            out.append(line[0] - sum(int(r["idle"][j]) for r in rounds[rnd]["replies"] if r.get("idle")))
        return out

    before: dict[int, tuple[int, int]] = {}  # EV -> (replay, updates) at the end of its last replied round
    missed: dict[int, list[int]] = {}  # EV -> rounds since then without its reply
    for rnd in sorted(rounds):
        replied = {int(r["ev"]) for r in rounds[rnd]["replies"]}
        for ev in range(cfg.num_evs):
            if ev not in replied:
                missed.setdefault(ev, []).append(rnd)
        for r in rounds[rnd]["replies"]:
            ev = int(r["ev"])
            if r.get("replay") is None or len(r.get("idle") or []) != len(r["sum"]):
                found.problems.append(f"round {rnd}: EV {ev}'s reply carries no replay size and idle slots")
                continue
            # A round without the EV's reply is dropped with its transitions where the EV did not finish it
            # (killed, refused); where it did and only its reply was lost on the way, its state went on from
            # it: each such round's counted slots are in this reply too, which the grid's counts give.
            gaps = [(m, idle) for m in missed.pop(ev, []) if (idle := idle_of(ev, m)) is not None]
            have = (int(r["replay"]), int(r.get("updates", 0)))
            # every EV state those rounds can leave (each finished with its reply lost, or dropped), with the
            # fewest such rounds that give it: states merge (equal counts, a full replay), so this stays small
            reach: dict[tuple[int, int], list[int]] = {before.get(ev, (0, 0)): []}
            for m, idle in gaps:
                for state, finished in list(reach.items()):
                    after = grown(state, idle)
                    if after not in reach or len(reach[after]) > len(finished) + 1:
                        reach[after] = finished + [m]
            candidates = [(finished, grown(state, r["idle"])) for state, finished in reach.items()]
            # the reading that explains the reply, else the nearest one (what is lost or over is counted from it)
            lost, want = min(candidates, key=lambda c: (c[1] != have, abs(c[1][0] - have[0]), len(c[0])))
            if want == have:
                found.lost_replies += [[m, ev] for m in lost]
            replay, updates = want
            if r["replay"] != replay:
                found.problems.append(f"round {rnd}: EV {ev} holds {r['replay']} transitions, "
                                      f"its counted slots give {replay}")
                found.lost_transitions += max(0, replay - r["replay"])
                found.doubled_transitions += max(0, r["replay"] - replay)
            if r.get("updates") != updates:
                found.problems.append(f"round {rnd}: EV {ev} made {r.get('updates')} gradient updates, "
                                      f"its episodes give {updates}")
            before[ev] = (int(r["replay"]), int(r.get("updates", 0)))


def episode_slots(cfg: RunSpec) -> int:
    """The slots of each episode of a run's grid (a launch starts it with the run's grid settings)."""
    from common import task
    from grid.service_config import GridServiceConfig

    return GridServiceConfig(**task.grid_settings(cfg)).slots_per_episode


def grid_episode_idle(log: Path) -> dict[int, tuple[int, int]]:
    """episode -> (idle EV-slots, EV-slots) as the grid logged it; the last line of each episode."""
    text = log.read_text(errors="replace") if log.exists() else ""
    return {int(m[1]): (int(m[4]), int(m[5])) for m in EPISODE_LINE.finditer(text)}


def _check_idle(found: RunCheck, cfg: RunSpec, rounds: Mapping[int, dict[str, Any]],
                logged: Mapping[int, tuple[int, int]]) -> None:
    for rnd in sorted(rounds):
        replies = rounds[rnd]["replies"]
        complete = len(replies) == cfg.num_evs
        for j in range(cfg.episodes_per_round):
            episode = rnd * cfg.episodes_per_round + j
            if episode not in logged:
                found.problems.append(f"episode {episode}: the grid logged no line for it")
                continue
            ours = sum(int(r["idle"][j]) for r in replies if r.get("idle"))  # a reply without them: reported above
            grid = logged[episode][0]
            if (complete and ours != grid) or ours > grid:
                found.problems.append(f"episode {episode}: the replies count {ours} idle slots, the grid {grid}")


def _check_twin(found: RunCheck, rounds: Mapping[int, dict[str, Any]], twin: Mapping[int, dict[str, Any]]) -> None:
    # a twin may run on past the run's rounds (a soak's first rounds as a shorter run's twin)
    last = max(rounds, default=-1)
    for rnd in sorted(set(rounds) | {r for r in twin if r <= last}):
        ours, theirs = rounds.get(rnd), twin.get(rnd)
        if ours is None or theirs is None:
            found.problems.append(f"round {rnd} is in only one of the run and its twin")
            continue
        if ours["global-sha256"] != theirs["global-sha256"]:
            found.problems.append(f"round {rnd}: the global model differs from the twin's")
        mine = {r["ev"]: r["sum"] for r in ours["replies"]}
        twins = {r["ev"]: r["sum"] for r in theirs["replies"]}
        if mine != twins:
            differ = sorted(ev for ev in set(mine) | set(twins) if mine.get(ev) != twins.get(ev))
            found.problems.append(f"round {rnd}: EVs {differ}' rewards differ from the twin's")


# What a SuperExec whose SuperLink was killed may print: it raises SIGINT in itself once its parent is gone
# (Flower's parent monitor), and the launcher's SIGTERM, should it come inside that exit's handler (on a
# loaded machine, past common.processes.stop_tree's settle time), is reported by Python as a race.
KILLED_PARENT = r"Signal 15 ignored due to race condition"


def _check_logs(found: RunCheck, logs: Path, allow: Sequence[str]) -> None:
    patterns = [re.compile(p) for p in allow]
    for path in sorted(logs.glob("*.log")):
        lines = path.read_text(errors="replace").splitlines()
        for i, line in enumerate(lines):
            if not line.startswith("Traceback"):
                continue
            # the exception's own line: the first line after the trace that is not indented
            what = next((x for x in lines[i + 1:] if x and not x.startswith((" ", "\t"))), "")
            if not any(p.search(what) for p in patterns):
                found.problems.append(f"{path.name}: Traceback ({what.strip()[:160]})")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fedv2g.run_check", description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="a fedv2g launch folder")
    parser.add_argument("--twin", type=Path, help="a fault-free launch folder of the same settings")
    parser.add_argument("--seen", type=Path, help="JSON: round file name -> its sha256 when it first appeared")
    parser.add_argument("--allow-traceback", nargs="*", default=[], help="patterns of expected exceptions")
    args = parser.parse_args(argv)
    seen = json.loads(args.seen.read_text()) if args.seen else None
    found = check_run(args.out, twin=args.twin, seen=seen, allow_traceback=args.allow_traceback)
    print(json.dumps(found.as_dict(), indent=1))
    return 0 if found.ok else 1


if __name__ == "__main__":
    sys.exit(main())
