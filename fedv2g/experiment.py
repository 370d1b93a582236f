"""Experiments: the five algorithms on the same seeds, worlds and days, and Table I over seeds (§IV.E).

    fedv2g experiment run --profile study --seeds 0 1 2 --out results/study [--algos fedsac sac-marl]
    fedv2g experiment table --out results/study        (run writes the tables and figures too)
    fedv2g experiment figures --out results/study

A run is one (algorithm, seed) pair: `fedv2g train`'s local engine with the profile's settings, then the
held-out evaluation of its last round (deterministic policy, the world's test protocol). Every run keeps
its own folder under `<out>/runs/<algo>-seed<S>/` (checkpoints, metrics.csv, eval.json); a finished run
(one with eval.json) is never redone, a stopped one resumes from its last round, and a changed setting
is refused naming it (the experiment's settings are recorded in `<out>/experiment.json`). The random,
always-charge and rule-based references (REFERENCES) are evaluated once per seed on the same days, the
clairvoyant reference (fedv2g.clairvoyant) once, since the test days do not depend on the seed.

The table gives mean ± 95 % confidence interval over seeds (Student's t with n - 1 degrees of freedom)
for every reward component and sigma_g, sigma_g's decline against `sac` (Table I (b)), Welch's t test
of fedsac against sac-marl on the seeds' test sums, and each algorithm's place between the random fleet
(0) and the clairvoyant schedule (1).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from common.algorithms import ALGOS
from common.stats import iqm, mean_ci, stratified_bootstrap
from fedv2g.engine import PROFILES, LocalEngine, TrainConfig, build_config

EXPERIMENT_FILE = "experiment.json"
COMPONENTS = ("sum", "power", "anxiety", "grid", "sigma_g_mw")
# The paper's Table I: (a) sum, power, anxiety, grid; (b) sigma_g in 1e-2 (of its own unit) and decline.
PAPER_TABLE_I = {
    "ddpg-marl": {"sum": -5855, "power": -211, "anxiety": -4136, "grid": -1508, "sigma_g": 12.41, "decline": 75.96},
    "td3-marl": {"sum": -4763, "power": 396, "anxiety": -3698, "grid": -1461, "sigma_g": 12.29, "decline": 76.2},
    "sac-marl": {"sum": -4412, "power": 519, "anxiety": -3790, "grid": -1141, "sigma_g": 9.19, "decline": 82.2},
    "fedsac": {"sum": -3720, "power": 550, "anxiety": -3227, "grid": -1043, "sigma_g": 8.63, "decline": 83.28},
    "sac": {"sigma_g": 51.63, "decline": 0.0},
}
# Profiles of an experiment: TrainConfig overrides on top of the local engine's `quick` profile.
EXPERIMENT_PROFILES: dict[str, dict[str, Any]] = {
    # For the tests: a 4-EV fleet, two episodes, three test days.
    "tiny": {"rounds": 2, "episodes_per_round": 1, "eval_days": 3, "world": {"fleet": {"n_evs": 4}},
             "agent": {"batch_size": 16}, "loop": {"learning_starts": 24, "gradient_steps_per_episode": 2}},
    # The study on 2 cores: quick's learning settings over the paper's six federated rounds, in the default
    # world (one simulation carried from day to day) and in the table-i world (every day afresh at 00:00).
    "study": {"rounds": 6, "episodes_per_round": 50},
    "study-table-i": {"rounds": 6, "episodes_per_round": 50, "world": "table-i"},
}


def run_config(profile: str, algo: str, seed: int, device: str = "cpu") -> TrainConfig:
    if profile not in EXPERIMENT_PROFILES:
        raise ValueError(f"unknown experiment profile {profile!r}; choose one of {', '.join(EXPERIMENT_PROFILES)}")
    return build_config("quick", {**EXPERIMENT_PROFILES[profile], "algo": algo, "seed": seed, "device": device})


def _settings(profile: str) -> dict[str, Any]:
    """What an experiment's runs are made of: a resumed experiment must keep it."""
    base = run_config(profile, "fedsac", 0).model_dump(mode="json", exclude={"algo", "seed", "device", "torch_threads"})
    return {"profile": profile, "quick": PROFILES["quick"], "train": base}


def check_settings(out: Path, profile: str) -> None:
    """Record the experiment's settings, or refuse a resume that changes them, naming each change."""
    path = out / EXPERIMENT_FILE
    now = _settings(profile)
    if path.exists():
        saved = json.loads(path.read_text())
        changed = sorted(_diff(saved, now))
        if changed:
            raise ValueError(f"{out} holds an experiment with other settings: {'; '.join(changed)}; "
                             "use another --out")
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(now, indent=1))


def _diff(a: Any, b: Any, where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b)) for d in _diff(a.get(k), b.get(k), f"{where}.{k}" if where else k)]
    return [] if a == b else [f"{where} = {a!r} in the experiment, {b!r} now"]


def run_dir(out: Path, algo: str, seed: int) -> Path:
    return out / "runs" / f"{algo}-seed{seed}"


def run_experiment(profile: str, seeds: Sequence[int], algos: Sequence[str], out: Path, *,
                   progress: bool = True, device: str = "cpu") -> list[dict[str, Any]]:
    """Train and evaluate every (algorithm, seed) not yet finished; returns every run's evaluation."""
    from tqdm.auto import tqdm

    from client.evaluation import evaluate

    unknown = [a for a in algos if a not in ALGOS]
    if unknown:
        raise ValueError(f"unknown algorithms {unknown}; choose from {', '.join(ALGOS)}")
    out = Path(out)
    check_settings(out, profile)
    todo = [(a, s) for s in seeds for a in algos if not (run_dir(out, a, s) / "eval.json").exists()]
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
            report = evaluate(engine.env, engine.agent, cfg.eval_days, trace=trace).as_dict()
            (folder / "g_test.json").write_text(json.dumps([round(g, 7) for g in trace]))  # Fig. 10
            (folder / "trip.json").write_text(json.dumps(trip_trace(engine.env, engine.agent)))  # Figs. 7-9
            # eval.json last: its presence marks the run finished
            (folder / "eval.json").write_text(json.dumps({**report, "algo": algo, "seed": seed,
                                                          "train_s": round(time.perf_counter() - t0, 1)}, indent=1))

    finally:
        bar.close()
    return collect(out)


# The reference policies evaluated once per seed (runs/references-seed{S}.json), in table order.
REFERENCES = ("random", "always-max", "rule-based")


def reference_policy(name: str, env: Any, seed: int) -> Any:
    """A reference policy by name for an environment: uniform random (seeded), always charge at the maximum,
    or the rule."""
    from client.evaluation import ConstantPolicy, RandomPolicy, RuleBasedPolicy

    if name == "random":
        return RandomPolicy.over(env.action_space, seed)
    if name == "always-max":
        return ConstantPolicy(1.0)
    if name == "rule-based":
        return RuleBasedPolicy.for_env(env)
    raise ValueError(f"unknown reference {name!r}; choose one of {', '.join(REFERENCES)}")


def write_references(profile: str, seed: int, out: Path, device: str = "cpu") -> Path:
    """The reference policies (REFERENCES) on the experiment's test days, once per seed. A file written
    before a reference was added is completed: only the missing references are evaluated."""
    from client.envs.fleet_env import FleetEnv
    from client.envs.grid_link import InProcessGridLink
    from client.evaluation import evaluate

    path = Path(out) / "runs" / f"references-seed{seed}.json"
    refs: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}
    missing = [name for name in REFERENCES if name not in refs]
    if missing:
        cfg = run_config(profile, "fedsac", seed, device)
        env = FleetEnv(cfg.world, InProcessGridLink(cfg.world.fleet.case))
        for name in missing:
            refs[name] = evaluate(env, reference_policy(name, env, seed), cfg.eval_days).as_dict()
        ordered = {**{name: refs[name] for name in REFERENCES}, **refs}
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(ordered, indent=1))
        tmp.replace(path)
    return path


CLAIRVOYANT_FILE = "clairvoyant.json"


def write_clairvoyant(profile: str, out: Path, sweeps: int = 6) -> Path:
    """The clairvoyant reference (fedv2g.clairvoyant) on the experiment's test days: once, since the test
    days, drivers and prices do not depend on the run seed."""
    from client.envs.fleet_env import FleetEnv
    from client.envs.grid_link import InProcessGridLink
    from fedv2g.clairvoyant import reference_report

    path = Path(out) / "runs" / CLAIRVOYANT_FILE
    if not path.exists():
        cfg = run_config(profile, "fedsac", 0)
        env = FleetEnv(cfg.world, InProcessGridLink(cfg.world.fleet.case))
        report = reference_report(env, cfg.eval_days, sweeps=sweeps)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(report, indent=1))
    return path


def write_deviation(profile: str, out: Path, algo: str, seed: int, days: int = 10) -> Path:
    """`fedv2g.clairvoyant.unilateral_gains` of a finished run's policy (or of a reference: `random`,
    `always-max` or `rule-based`) on the first `days` test days: <out>/runs/deviation-<algo>-seed<S>.json."""
    from client.envs.fleet_env import FleetEnv
    from client.envs.grid_link import InProcessGridLink
    from fedv2g.clairvoyant import unilateral_gains

    cfg = run_config(profile, "fedsac" if algo in REFERENCES else algo, seed)
    if algo in REFERENCES:
        env = FleetEnv(cfg.world, InProcessGridLink(cfg.world.fleet.case))
        policy = reference_policy(algo, env, seed)
    else:
        folder = run_dir(out, algo, seed)
        if not (folder / "eval.json").exists():
            raise ValueError(f"{folder}: not a finished run")
        engine = LocalEngine(cfg, folder, progress=False)
        engine.resume()
        env, policy = engine.env, engine.agent
    report = {"algo": algo, "seed": seed, **unilateral_gains(env, policy, days)}
    path = Path(out) / "runs" / f"deviation-{algo}-seed{seed}.json"
    path.write_text(json.dumps(report, indent=1))
    return path


def trip_trace(env: Any, policy: Any, seed: int = 20_000) -> dict[str, Any]:
    """The five-weekday trip of §IV.C with the deterministic policy: for the first EV of each driver kind,
    its requested and applied rate, the normalised price it sees, its SoC and whether it is plugged in."""
    from client.evaluation import requested
    from common.scenarios import WeekdayTrip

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


def _episodes_left(cfg: TrainConfig, folder: Path) -> int:
    done = len(list((folder / "checkpoints").glob("round-*.pt"))) if folder.exists() else 0
    return max(0, cfg.rounds - done) * cfg.episodes_per_round


def collect(out: Path) -> list[dict[str, Any]]:
    """Every finished run's evaluation, and the references (REFERENCES) as algos of their own names."""
    rows = [json.loads(p.read_text()) for p in sorted((Path(out) / "runs").glob("*/eval.json"))]
    for p in sorted((Path(out) / "runs").glob("references-seed*.json")):
        seed = int(p.stem.rsplit("seed", 1)[1])
        rows += [{**r, "algo": name, "seed": seed} for name, r in json.loads(p.read_text()).items()]
    clairvoyant = Path(out) / "runs" / CLAIRVOYANT_FILE
    if clairvoyant.exists():  # one row: the test world is the same for every seed
        rows.append({**json.loads(clairvoyant.read_text()), "algo": "clairvoyant", "seed": 0})
    return rows


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per algorithm: mean and CI of each component over seeds, sigma_g's decline against sac, Welch's test."""
    from scipy import stats

    from client.evaluation import sigma_g_decline

    by: dict[str, dict[int, dict[str, Any]]] = {}
    for r in rows:
        by.setdefault(r["algo"], {})[int(r["seed"])] = r
    sac = by.get("sac", {})
    table: dict[str, Any] = {}
    for algo, runs in by.items():
        seeds = sorted(runs)
        entry: dict[str, Any] = {"seeds": seeds}
        for k in COMPONENTS:
            m, h = mean_ci([runs[s][k] for s in seeds])
            entry[k] = {"mean": m, "ci95": h}
        paired = [s for s in seeds if s in sac]
        if paired:
            m, h = mean_ci([100.0 * sigma_g_decline(runs[s]["sigma_g_mw"], sac[s]["sigma_g_mw"]) for s in paired])
            entry["sigma_g_decline_pct"] = {"mean": m, "ci95": h, "seeds": paired}
        table[algo] = entry
    ref = by.get("clairvoyant", {}).get(0)
    random = by.get("random", {})
    if ref is not None:
        from fedv2g.clairvoyant import place

        for algo, runs in by.items():
            paired = [s for s in sorted(runs) if s in random]
            if paired and algo != "random":
                m, h = mean_ci([place(runs[s]["sum"], random[s]["sum"], ref["sum"]) for s in paired])
                table[algo]["place"] = {"mean": m, "ci95": h, "seeds": paired}
        table["clairvoyant"]["upper_bound_sum"] = ref["upper_bound_sum"]
        m, h = mean_ci([place(ref["upper_bound_sum"], random[s]["sum"], ref["sum"]) for s in sorted(random)])
        table["clairvoyant"]["upper_bound_place"] = {"mean": m, "ci95": h}
    for algo, runs in by.items():
        days = [runs[s].get("day_sums") or [] for s in sorted(runs)]
        if algo != "clairvoyant" and days and all(days):
            # rliable's few-run report: the seed-days pooled, with the seeds and the days both resampled
            mean, lo, hi = stratified_bootstrap(days, lambda v: sum(v) / len(v))
            middle, mlo, mhi = stratified_bootstrap(days, iqm)
            table[algo]["per_day"] = {"mean": mean, "mean_ci95": [lo, hi], "iqm": middle, "iqm_ci95": [mlo, mhi],
                                      "seed_days": sum(len(d) for d in days)}
    test = None
    if len(by.get("fedsac", {})) >= 2 and len(by.get("sac-marl", {})) >= 2:
        a = [r["sum"] for r in by["fedsac"].values()]
        b = [r["sum"] for r in by["sac-marl"].values()]
        t, p = stats.ttest_ind(a, b, equal_var=False)
        test = {"test": "Welch's t on the seeds' test sums, fedsac vs sac-marl", "t": float(t), "p": float(p),
                "n": [len(a), len(b)]}
    return {"algorithms": table, "fedsac_vs_sac_marl": test}


ORDER = ("fedsac", "fedsac-per", "sac-marl", "td3-marl", "ddpg-marl", "sac", *REFERENCES, "clairvoyant")


def markdown(summary: dict[str, Any]) -> str:
    algos = sorted(summary["algorithms"], key=lambda a: ORDER.index(a) if a in ORDER else len(ORDER))

    def cell(e: dict[str, float], fmt: str = ".1f") -> str:
        return f"{e['mean']:{fmt}} ± {e['ci95']:{fmt}}" if not math.isnan(e["ci95"]) else f"{e['mean']:{fmt}}"

    lines = ["(a) Cumulative test rewards per EV (mean ± 95 % CI over seeds; the paper's Table I in brackets); "
             "place: the test sum between the random fleet (0) and the clairvoyant schedule (1)", "",
             "| | seeds | sum | power | anxiety | grid | place |", "|---|---|---|---|---|---|---|"]
    for a in algos:
        e, p = summary["algorithms"][a], PAPER_TABLE_I.get(a, {})
        paper = {k: f" ({p[k]})" if k in p else "" for k in ("sum", "power", "anxiety", "grid")}
        where = cell(e["place"], ".3f") if "place" in e else ""
        lines.append(f"| {a} | {len(e['seeds'])} | " + " | ".join(cell(e[k]) + paper[k] for k in
                                                                   ("sum", "power", "anxiety", "grid"))
                     + f" | {where} |")
    ref = summary["algorithms"].get("clairvoyant")
    if ref and "upper_bound_sum" in ref:
        lines += ["", f"clairvoyant: a feasible schedule scored exactly (a lower bound on the best sum); no schedule "
                  f"earns more than {ref['upper_bound_sum']:.1f} (the grid-free relaxation, an upper bound; "
                  f"place {cell(ref['upper_bound_place'], '.3f')})."]
    lines += ["", "(b) Standard deviation of the power change g_t and its decline against sac", "",
              "| | sigma_g (MW) | decline vs sac (%) | the paper: sigma_g (1e-2), decline |", "|---|---|---|---|"]
    for a in algos:
        e, p = summary["algorithms"][a], PAPER_TABLE_I.get(a, {})
        decline = cell(e["sigma_g_decline_pct"]) if "sigma_g_decline_pct" in e else ""
        paper = f"{p['sigma_g']}, {p['decline']} %" if "sigma_g" in p else ""
        lines.append(f"| {a} | {cell(e['sigma_g_mw'], '.4f')} | {decline} | {paper} |")
    daily = [a for a in algos if "per_day" in summary["algorithms"][a]]
    if daily:
        lines += ["", "(c) Sum reward per EV and test day, the seed-days pooled: mean and interquartile mean (IQM), "
                  "each with a stratified bootstrap 95 % interval (seeds and test days resampled, 2,000 draws)", "",
                  "| | seed-days | mean | mean 95 % | IQM | IQM 95 % |", "|---|---|---|---|---|---|"]
        for a in daily:
            d = summary["algorithms"][a]["per_day"]
            (lo, hi), (ilo, ihi) = d["mean_ci95"], d["iqm_ci95"]
            lines.append(f"| {a} | {d['seed_days']} | {d['mean']:.2f} | [{lo:.2f}, {hi:.2f}] | {d['iqm']:.2f} | "
                         f"[{ilo:.2f}, {ihi:.2f}] |")
    test = summary["fedsac_vs_sac_marl"]
    if test:
        lines += ["", f"{test['test']}: t = {test['t']:.2f}, p = {test['p']:.3g} (n = {test['n'][0]}, {test['n'][1]})."]
    return "\n".join(lines)


def write_tables(out: Path) -> tuple[Path, Path]:
    summary = summarise(collect(out))
    md, js = Path(out) / "table.md", Path(out) / "table.json"
    md.write_text(markdown(summary) + "\n")
    js.write_text(json.dumps(summary, indent=1))
    return md, js


# ---------------------------------------------------------------- figures (paper Figs. 6, 10, 11)

ALGO_COLOURS = {"fedsac": "tab:red", "sac-marl": "tab:blue", "td3-marl": "tab:green", "ddpg-marl": "tab:purple",
                "sac": "tab:gray", "fedsac-per": "tab:orange"}


def _curves(out: Path, algo: str, key: str) -> tuple[Any, Any, list[int]]:
    """(episodes, (seeds, episodes) array of `key` per episode, round starts) of an algorithm's finished runs."""
    import csv

    import numpy as np

    runs = sorted(p.parent for p in (Path(out) / "runs").glob(f"{algo}-seed*/eval.json"))
    series, rounds = [], []
    for run in runs:
        with (run / "metrics.csv").open() as f:
            rows = list(csv.DictReader(f))
        series.append([float(r[key]) for r in rows])
        rounds = [i for i in range(1, len(rows)) if rows[i]["round"] != rows[i - 1]["round"]]
    if not series:
        return None, None, []
    n = min(len(s) for s in series)
    return np.arange(n), np.array([s[:n] for s in series]), rounds


def _band(ax: Any, x: Any, ys: Any, colour: str, label: str, window: int) -> None:
    """Mean over seeds (smoothed) with a band of +- one standard deviation over seeds."""
    from fedv2g.plots import smooth

    mean = smooth(ys.mean(axis=0), window)
    sd = smooth(ys.std(axis=0), window)
    xs = x[len(x) - len(mean):]
    ax.plot(xs, mean, color=colour, lw=1.5, label=f"{label} ({len(ys)} seeds)")
    ax.fill_between(xs, mean - sd, mean + sd, color=colour, alpha=0.2, lw=0)


def write_figures(out: Path, fig_dir: Path | None = None) -> list[Path]:
    """Fig. 6 (fedsac's reward components over training, rounds marked), Figs. 7-9 (fedsac's five-weekday
    trip, one EV of each driver kind: rate against the normalised price, and SoC), Fig. 10 (the fleet's
    hourly power change on the test days per algorithm), Fig. 11 (every algorithm's training curve);
    PNG and PDF."""
    import numpy as np

    from fedv2g.plots import _pyplot

    plt = _pyplot()
    fig_dir = Path(fig_dir or Path(out) / "figures")
    fig_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        for ext in ("png", "pdf"):
            fig.savefig(fig_dir / f"{name}.{ext}", dpi=130)
            written.append(fig_dir / f"{name}.{ext}")
        plt.close(fig)

    x, _, rounds = _curves(out, "fedsac", "sum")
    if x is not None:
        fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
        for ax, key in zip(axes.ravel(), ("power", "anxiety", "grid", "sum"), strict=True):
            x, ys, rounds = _curves(out, "fedsac", key)
            _band(ax, x, ys, ALGO_COLOURS["fedsac"], "fedsac", max(1, len(x) // 40))
            for r in rounds:
                ax.axvline(r, color="0.6", ls=":", lw=0.8)
            ax.set_title(f"{key} reward per episode (mean over EVs)")
        for ax in axes[1]:
            ax.set_xlabel("episode (dotted: FedAvg between rounds)")
        save(fig, "fig6_fedsac_reward_components")

    fig, ax = plt.subplots(figsize=(8, 4.5))
    drawn = False
    for algo, colour in ALGO_COLOURS.items():
        x, ys, rounds = _curves(out, algo, "sum")
        if x is not None:
            _band(ax, x, ys, colour, algo, max(1, len(x) // 40))
            drawn = True
    if drawn:
        ax.set_xlabel("episode")
        ax.set_ylabel("sum reward per episode (mean over EVs)")
        ax.set_title("Training curves (smoothed mean over seeds, band: one standard deviation)")
        ax.legend(fontsize=8)
        save(fig, "fig11_training_curves")
    else:
        plt.close(fig)

    trip_path = Path(out) / "runs" / "fedsac-seed0" / "trip.json"
    if trip_path.exists():
        trip = json.loads(trip_path.read_text())
        for n, (kind, ev) in enumerate(trip["evs"].items(), start=7):
            fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
            hours = np.arange(trip["slots"])
            rate = np.array(ev["a_applied"])
            top.bar(hours, rate, width=0.9, color=np.where(rate >= 0, "tab:red", "tab:green"))
            top.set_ylabel("rate a_t (SoC/h)")
            twin = top.twinx()
            twin.plot(hours, ev["price_norm"], color="k", lw=1.0)
            twin.set_ylabel("normalised price xi_t")
            top.set_title(f"fedsac, seed 0: the five-weekday trip from {trip['start']}, {kind} driver (EV {ev['ev']})")
            bottom.plot(hours, ev["soc"], color="tab:blue")
            bottom.fill_between(hours, 0, 1, where=~np.array(ev["plugged"], dtype=bool), color="0.9", step="mid",
                                label="driving")
            bottom.set_ylim(0, 1.02)
            bottom.set_ylabel("SoC")
            bottom.set_xlabel("hour from Monday 00:00")
            bottom.legend(loc="lower right", fontsize=8)
            save(fig, f"fig{n}_trip_{kind.replace(' ', '')}")

    traces = {}
    for algo in ALGO_COLOURS:
        path = Path(out) / "runs" / f"{algo}-seed0" / "g_test.json"
        if path.exists():
            traces[algo] = np.array(json.loads(path.read_text()))
    if traces:
        fig, axes = plt.subplots(len(traces), 1, figsize=(10, 1.8 * len(traces) + 0.6), sharex=True, sharey=True,
                                 squeeze=False)
        for ax, (algo, g) in zip(axes[:, 0], traces.items(), strict=True):
            ax.bar(np.arange(len(g)), g, width=1.0, color=np.where(g >= 0, "tab:red", "tab:green"))
            ax.set_ylabel("g_t (MW)")
            ax.set_title(f"{algo}, seed 0: sigma_g = {g.std():.4f} MW", fontsize=9)
        axes[-1, 0].set_xlabel("hour of the test (100 held-out weekdays)")
        save(fig, "fig10_power_change")
    return written
