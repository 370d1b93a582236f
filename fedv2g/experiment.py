"""Experiments: the five algorithms on the same seeds, worlds and days (§IV.E), trained and evaluated.

    fedv2g experiment run --profile study --seeds 0 1 2 --out results/study [--algos fedsac sac-marl]
    fedv2g experiment table --out results/study        (run writes the tables and figures too)
    fedv2g experiment figures --out results/study

A run is one (algorithm, seed) pair: `fedv2g train`'s local engine with the profile's settings and its policy
head's tuning (common.run_profiles.HEAD_TUNING), then the held-out evaluation of its last round on the world's test
protocol, by its mean action and by its seeded draws. Every run keeps
its own folder under `<out>/runs/<algo>-seed<S>/` (checkpoints, metrics.csv, eval.json in the layout of
fedv2g.results); a finished run (one with eval.json) is never redone, a stopped one resumes from its last
round, and a changed setting is refused naming it (the experiment's settings are recorded in
`<out>/experiment.json`). The reference policies (client.evaluation.REFERENCES: random, always-charge,
rule-based, least-laxity, spread) are evaluated once per seed on the same days, the clairvoyant reference
(fedv2g.clairvoyant) once, since the test days do not depend on the seed. The tables over seeds are
fedv2g.tables', the figures fedv2g.plots'.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from client.evaluation import REFERENCES
from common.algorithms import ALGOS, head
from common.files import atomic_write
from common.run_profiles import HEAD_TUNING, build_spec
from common.run_spec import RunSpec, run_key
from common.saved_run_config import canonical_world, from_train_config, saved_spec
from fedv2g.engine import LocalEngine
from fedv2g.results import EVAL_FILE, EXPERIMENT_FILE, clairvoyant_path, read_eval, references_path, run_dir, write_eval

PROFILES = ("tiny", "study", "study-table-i")  # common.run_profiles.PROFILES: what each sets
# What the runs of one experiment may differ in: their algorithm and seed, and where they run.
PER_RUN = ("algo", "seed", "device", "torch-threads")


def run_config(profile: str, algo: str, seed: int, device: str = "cpu") -> RunSpec:
    """One run's settings: the profile's, with the tuning of the algorithm's policy head (HEAD_TUNING)."""
    if profile not in PROFILES:
        raise ValueError(f"unknown experiment profile {profile!r}; choose one of {', '.join(PROFILES)}")
    return build_spec(profile, {**HEAD_TUNING.get(head(algo), {}), "algo": algo, "seed": seed, "device": device})


def _tuning() -> dict[str, dict[str, Any]]:
    """HEAD_TUNING in run-config spelling, less what a run may differ in (PER_RUN)."""
    return {name: {run_key(k): v for k, v in tuned.items() if run_key(k) not in PER_RUN}
            for name, tuned in HEAD_TUNING.items()}


def _settings(profile: str) -> dict[str, Any]:
    """What an experiment's runs are made of: a resumed experiment must keep it."""
    spec = run_config(profile, "fedsac", 0).to_flower()
    return {"profile": profile, "spec": {k: v for k, v in spec.items() if k not in PER_RUN}, "tuning": _tuning()}


def _recorded(saved: dict[str, Any]) -> dict[str, Any]:
    """An experiment file's settings as _settings gives them; a file of the local engine's earlier config
    layout ("train": rounds, loop, agent and a whole world) is read into the run spec's fields. A file written
    before the heads' tuning was recorded holds only Gaussian and deterministic runs, which no tuning touches: it
    is read as holding today's (a discrete run of other settings is still refused, by its own checkpoint)."""
    if "train" in saved:
        flower = saved_spec(from_train_config(saved["train"])).to_flower()
        saved = {"profile": saved["profile"], "spec": {k: v for k, v in flower.items() if k not in PER_RUN}}
    elif "world" in saved.get("spec", {}):  # its world as _settings writes one (common.saved_run_config)
        saved = {**saved, "spec": {**saved["spec"], "world": canonical_world(saved["spec"]["world"])}}
    return {"tuning": _tuning(), **saved}


def check_settings(out: Path, profile: str) -> None:
    """Record the experiment's settings, or refuse a resume that changes them, naming each change."""
    path = out / EXPERIMENT_FILE
    now = _settings(profile)
    if path.exists():
        saved = _recorded(json.loads(path.read_text()))
        changed = sorted(_diff(saved, now))
        if changed:
            raise ValueError(f"{out} holds an experiment with other settings: {'; '.join(changed)}; "
                             "use another --out")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(path, json.dumps(now, indent=1))


def _diff(a: Any, b: Any, where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in _diff(a.get(k), b.get(k), f"{where}.{k}" if where else k)]
    return [] if a == b else [f"{where} = {a!r} in the experiment, {b!r} now"]


def run_experiment(profile: str, seeds: Sequence[int], algos: Sequence[str], out: Path, *,
                   progress: bool = True, device: str = "cpu") -> list[dict[str, Any]]:
    """Train and evaluate every (algorithm, seed) not yet finished; returns every run's evaluation
    (fedv2g.tables.collect's rows)."""
    from tqdm.auto import tqdm

    from client.evaluation import SAMPLED_TEST_SEED, evaluate_trained
    from fedv2g.tables import SAMPLED, collect

    unknown = [a for a in algos if a not in ALGOS]
    if unknown:
        raise ValueError(f"unknown algorithms {unknown}; choose from {', '.join(ALGOS)}")
    out = Path(out)
    check_settings(out, profile)
    todo = [(a, s) for s in seeds for a in algos if not (run_dir(out, a, s) / EVAL_FILE).exists()]
    episodes = {(a, s): _episodes_left(run_config(profile, a, s, device), run_dir(out, a, s)) for a, s in todo}
    for seed in seeds:  # the references first, once per seed, on the same days and world
        write_references(profile, seed, out, device)
    write_clairvoyant(profile, out)
    bar = tqdm(total=sum(episodes.values()), desc=f"experiment {profile}", unit="ep", disable=not progress,
               dynamic_ncols=True)
    try:
        for algo, seed in todo:
            cfg = run_config(profile, algo, seed, device)
            folder = run_dir(out, algo, seed)
            engine = LocalEngine(cfg, folder, progress=False)
            engine.resume()
            bar.set_postfix(run=f"{algo} seed {seed}")
            t0 = time.perf_counter()
            engine.train(on_episode=lambda _m: bar.update(1))
            trace: list[float] = []
            report = evaluate_trained(engine.env, engine.agent, cfg.eval_days, "mean", trace=trace).as_dict()
            # the same policy tested by its seeded draws: a row of its own (fedv2g.tables.SAMPLED)
            sampled = {**evaluate_trained(engine.env, engine.agent, cfg.eval_days, "sample").as_dict(),
                       "test_seed": SAMPLED_TEST_SEED}
            atomic_write(folder / "g_test.json", json.dumps([round(g, 7) for g in trace]))  # Fig. 10
            atomic_write(folder / "trip.json", json.dumps(trip_trace(engine.env, engine.agent)))  # Figs. 7-9
            # eval.json last: its presence marks the run finished
            write_eval(folder / EVAL_FILE, {algo: report, algo + SAMPLED: sampled},
                       {"algo": algo, "seed": seed, "train_s": round(time.perf_counter() - t0, 1)})
    finally:
        bar.close()
    return collect(out)


def write_references(profile: str, seed: int, out: Path, device: str = "cpu") -> Path:
    """The reference policies (REFERENCES) on the experiment's test days, once per seed. A file written
    before a reference was added is completed: only the missing references are evaluated."""
    from client.envs.fleet_env import FleetEnv
    from client.envs.grid_link import InProcessGridLink
    from client.evaluation import reference_reports

    path = references_path(out, seed)
    refs: dict[str, Any] = read_eval(path).policies if path.exists() else {}
    missing = [name for name in REFERENCES if name not in refs]
    if missing:
        cfg = run_config(profile, "fedsac", seed, device)
        env = FleetEnv(cfg.world_config(), InProcessGridLink(cfg.world.fleet.case))
        refs.update({name: r.as_dict() for name, r in reference_reports(env, cfg.eval_days, seed, missing).items()})
        ordered = {**{name: refs[name] for name in REFERENCES}, **refs}
        path.parent.mkdir(parents=True, exist_ok=True)
        write_eval(path, ordered, {"seed": seed})
    return path


def write_clairvoyant(profile: str, out: Path, sweeps: int = 6) -> Path:
    """The clairvoyant reference (fedv2g.clairvoyant) on the experiment's test days: once, since the test
    days, drivers and prices do not depend on the run seed."""
    from client.envs.fleet_env import FleetEnv
    from client.envs.grid_link import InProcessGridLink
    from fedv2g.clairvoyant import reference_report

    path = clairvoyant_path(out)
    if not path.exists():
        cfg = run_config(profile, "fedsac", 0)
        env = FleetEnv(cfg.world_config(), InProcessGridLink(cfg.world.fleet.case))
        report = reference_report(env, cfg.eval_days, sweeps=sweeps)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_eval(path, {"clairvoyant": report})
    return path


def write_deviation(profile: str, out: Path, algo: str, seed: int, days: int = 10, overwrite: bool = False) -> Path:
    """`fedv2g.clairvoyant.unilateral_gains` of a finished run's policy (or of a reference, one of REFERENCES:
    `random`, `always-max`, `rule-based`, `least-laxity` or `spread`) on the first `days` test days:
    <out>/runs/deviation-<algo>-seed<S>.json. One of other days already there is kept unless `overwrite`."""
    from client.envs.fleet_env import FleetEnv
    from client.envs.grid_link import InProcessGridLink
    from client.evaluation import reference_policy
    from fedv2g.clairvoyant import unilateral_gains

    path = Path(out) / "runs" / f"deviation-{algo}-seed{seed}.json"
    if path.exists() and not overwrite and json.loads(path.read_text()).get("days") != days:
        raise ValueError(f"{path} holds the deviation over {json.loads(path.read_text()).get('days')} test days, "
                         f"not {days}: it is kept; pass --overwrite to replace it")
    cfg = run_config(profile, "fedsac" if algo in REFERENCES else algo, seed)
    if algo in REFERENCES:
        env = FleetEnv(cfg.world_config(), InProcessGridLink(cfg.world.fleet.case))
        policy = reference_policy(algo, env, seed)
    else:
        folder = run_dir(out, algo, seed)
        if not (folder / EVAL_FILE).exists():
            raise ValueError(f"{folder}: not a finished run")
        engine = LocalEngine(cfg, folder, progress=False)
        engine.resume()
        env, policy = engine.env, engine.agent
    report = {"algo": algo, "seed": seed, **unilateral_gains(env, policy, days)}
    atomic_write(path, json.dumps(report, indent=1))
    return path


def trip_trace(env: Any, policy: Any, seed: int = 20_000) -> dict[str, Any]:
    """The five-weekday trip of §IV.C with the deterministic policy: for the first EV of each driver kind,
    its requested and applied rate, the normalised price it sees, its SoC and whether it is plugged in."""
    from client.evaluation import requested
    from common.ev_world.scenarios import WeekdayTrip

    obs = env.reset(seed=seed, options={"scenario": WeekdayTrip()})
    first = {int(k): int(i) for i, k in reversed(list(enumerate(env.kind)))}
    keys = ("a_applied", "price_norm", "soc", "plugged")
    rows: dict[int, dict[str, list[float]]] = {k: {key: [] for key in keys} for k in first}
    for _ in range(env.n_slots):
        obs, _, _, _, info = env.step(requested(policy, obs).reshape(-1))
        for kind, i in first.items():
            for key in keys:
                rows[kind][key].append(float(info[key][i]))
    return {"start": str(env.start_date), "slots": env.n_slots,
            "evs": {f"kind {kind + 1}": {"ev": first[kind], **rows[kind]} for kind in sorted(first)}}


def _episodes_left(cfg: RunSpec, folder: Path) -> int:
    done = len(list((folder / "checkpoints").glob("round-*.pt"))) if folder.exists() else 0
    return max(0, cfg.num_server_rounds - done) * cfg.episodes_per_round
