"""Learner variants on the quick budget, each placed between the random fleet (0) and the clairvoyant (1).

    python -m bench.variants [--variants NAME ...] [--seeds 0] [--worlds paper table-i] [--jobs 2]
                             [--out results/variants/quick.jsonl]

A variant is an algorithm and its departures from the `quick` profile (VARIANTS). Each (variant, world,
seed) trains with the local engine (fedv2g.engine.LocalEngine, one torch thread), is tested on the
world's 100 held-out weekdays by its mean action and by its seeded draws (client.evaluation.evaluate_trained),
and its test sums are placed against the committed random fleet of the same seed and the committed
clairvoyant of the same world (`results/study` for the default world, `results/study-table-i-now` for
table-i). One JSON line per run is appended to --out, with the run's place in both modes, its reward
components, its train and test time and its `sum` per training episode; a run already in --out is not
run again, so a stopped bench resumes; the table of every run in --out is rewritten beside it (`.md`,
`markdown`). `--jobs` runs that many trainings side by side (2 on 2 cores).
Last line: one JSON object, the runs of this call.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ROOT = Path(__file__).resolve().parents[1]
# Each world's committed yardsticks: references-seed<S>.json (random) and clairvoyant.json.
YARDSTICKS = {"paper": ROOT / "results" / "study", "table-i": ROOT / "results" / "study-table-i-now"}

# name -> (algorithm, RunSpec fields over the quick profile)
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "fedsac": ("fedsac", {}),
    "sac-marl": ("sac-marl", {}),
    "fedsac-discrete": ("fedsac-discrete", {}),
    "sac-marl-discrete": ("sac-marl-discrete", {}),
    # federated more often: 12 rounds of 10 episodes (the same 120 episodes)
    "fedsac-discrete-r12": ("fedsac-discrete", {"num_server_rounds": 12, "episodes_per_round": 10}),
    "fedsac-discrete-r12-phase": ("fedsac-discrete", {"num_server_rounds": 12, "episodes_per_round": 10,
                                                      "ev_phase": True}),
    "fedsac-discrete-phase": ("fedsac-discrete", {"ev_phase": True}),
    # the prior: least laxity fills the warm-up's replay
    "fedsac-discrete-llf": ("fedsac-discrete", {"warmup_policy": "least-laxity"}),
    "sac-marl-discrete-llf": ("sac-marl-discrete", {"warmup_policy": "least-laxity"}),
    # (the prior alone is the least-laxity reference's row: the policy each EV runs in its warm-up)
    # least laxity's test as a guard on whatever the policy chose
    "fedsac-discrete-guard": ("fedsac-discrete", {"deadline_guard": True}),
    "sac-marl-discrete-guard": ("sac-marl-discrete", {"deadline_guard": True}),
    "fedsac-guard": ("fedsac", {"deadline_guard": True}),
    "fedsac-discrete-guard-phase": ("fedsac-discrete", {"deadline_guard": True, "ev_phase": True}),
    "fedsac-discrete-guard-r12": ("fedsac-discrete", {"deadline_guard": True, "num_server_rounds": 12,
                                                      "episodes_per_round": 10}),
    "fedsac-discrete-guard-g99": ("fedsac-discrete", {"deadline_guard": True, "gamma": 0.99}),
    # the averaged critics also copied into the target critics at each round
    "fedsac-discrete-sync": ("fedsac-discrete", {"sync_targets": True}),
    "fedsac-discrete-guard-sync": ("fedsac-discrete", {"deadline_guard": True, "sync_targets": True}),
    "sac-marl-discrete-guard-g99": ("sac-marl-discrete", {"deadline_guard": True, "gamma": 0.99}),
    "fedsac-discrete-guard-g99-phase": ("fedsac-discrete", {"deadline_guard": True, "gamma": 0.99, "ev_phase": True}),
    # g_{t-1} and the EV's own g_i,{t-1} in the state: what the others did in the last slot
    "fedsac-discrete-guard-grid": ("fedsac-discrete", {"deadline_guard": True, "observe_grid": True}),
    # FedPer: each EV keeps its own output layers (the logits and Q(s, .) heads), the rest averaged
    "fedsac-discrete-per": ("fedsac-discrete-per", {}),
    "fedsac-discrete-per-guard": ("fedsac-discrete-per", {"deadline_guard": True}),
    # a more stochastic policy: the target entropy at 0.6 log K
    "fedsac-discrete-guard-ent6": ("fedsac-discrete", {"deadline_guard": True, "target_entropy_scale": 0.6}),
    "fedsac-discrete-guard-01-ent6": ("fedsac-discrete", {"deadline_guard": True, "action_levels": "0 1",
                                                          "target_entropy_scale": 0.6}),
    # the temperature against the critics' scale: rewards / 10 (the same objective with alpha 10x larger)
    "fedsac-discrete-rs01": ("fedsac-discrete", {"reward_scale": 0.1}),
    "sac-marl-discrete-rs01": ("sac-marl-discrete", {"reward_scale": 0.1}),
    "fedsac-discrete-rs01-guard": ("fedsac-discrete", {"reward_scale": 0.1, "deadline_guard": True}),
    "fedsac-discrete-rs01-phase": ("fedsac-discrete", {"reward_scale": 0.1, "ev_phase": True}),
    "fedsac-discrete-alpha02": ("fedsac-discrete", {"init_alpha": 0.2}),
    "fedsac-discrete-rs005": ("fedsac-discrete", {"reward_scale": 0.05}),
    "fedsac-discrete-rs01-g99": ("fedsac-discrete", {"reward_scale": 0.1, "gamma": 0.99}),
    "fedsac-discrete-rs01-ent5": ("fedsac-discrete", {"reward_scale": 0.1, "target_entropy_scale": 0.5}),
    "fedsac-discrete-rs01-levels3": ("fedsac-discrete", {"reward_scale": 0.1, "action_levels": "-0.2 0 1"}),
    "fedsac-discrete-rs01-r12": ("fedsac-discrete", {"reward_scale": 0.1, "num_server_rounds": 12,
                                                     "episodes_per_round": 10}),
    "fedsac-discrete-rs01-llf": ("fedsac-discrete", {"reward_scale": 0.1, "warmup_policy": "least-laxity"}),
    # a larger update budget: 24 gradient steps per episode, or batches of 256
    "fedsac-discrete-rs01-gs24": ("fedsac-discrete", {"reward_scale": 0.1, "gradient_steps": 24}),
    "fedsac-discrete-rs01-b256": ("fedsac-discrete", {"reward_scale": 0.1, "batch_size": 256}),
    "fedsac-discrete-guard-levels": ("fedsac-discrete", {"deadline_guard": True, "action_levels": "-0.2 0 1"}),
}


def _place(value: float, random: float, reference: float) -> float:
    return (value - random) / (reference - random)


def yardsticks(world: str, seed: int) -> tuple[float, float]:
    """(random's test sum for `seed`, the clairvoyant's) as committed for `world`."""
    from fedv2g.results import clairvoyant_path, read_eval, references_path

    folder = YARDSTICKS[world]
    random = read_eval(references_path(folder, seed)).policies["random"]["sum"]
    return float(random), float(read_eval(clairvoyant_path(folder)).policies["clairvoyant"]["sum"])


def run_one(name: str, world: str, seed: int) -> dict[str, Any]:
    import csv

    from client.evaluation import SAMPLED_TEST_SEED, evaluate_trained
    from common.run_profiles import build_spec
    from fedv2g.engine import LocalEngine

    algo, overrides = VARIANTS[name]
    spec = build_spec("quick", {"algo": algo, "seed": seed, "world": world, "torch_threads": 1, **overrides})
    random, clairvoyant = yardsticks(world, seed)
    with tempfile.TemporaryDirectory() as tmp:
        engine = LocalEngine(spec, Path(tmp) / "run", progress=False)
        t0 = time.perf_counter()
        engine.train()
        train_s = time.perf_counter() - t0
        with open(Path(tmp) / "run" / "metrics.csv") as f:
            sums = [round(float(r["sum"]), 3) for r in csv.DictReader(f)]
        t0 = time.perf_counter()
        mean = evaluate_trained(engine.env, engine.agent, spec.eval_days, "mean")
        sample = evaluate_trained(engine.env, engine.agent, spec.eval_days, "sample")
        test_s = time.perf_counter() - t0
    return {"variant": name, "algo": algo, "overrides": overrides, "world": world, "seed": seed,
            "place_mean": round(_place(mean.sum, random, clairvoyant), 4),
            "place_sample": round(_place(sample.sum, random, clairvoyant), 4), "test_seed": SAMPLED_TEST_SEED,
            "mean": {k: round(getattr(mean, k), 5) for k in ("sum", "power", "anxiety", "grid", "sigma_g_mw")},
            "sample": {k: round(getattr(sample, k), 5) for k in ("sum", "power", "anxiety", "grid", "sigma_g_mw")},
            "train_s": round(train_s, 1), "test_s": round(test_s, 1), "episode_sums": sums}


def markdown(rows: list[dict[str, Any]]) -> str:
    """Every run of --out as a table: its settings, its place by mean action and by draws, its test components
    (mean action), its training time, and its training curve's end against its best (25-episode means)."""
    lines = ["| variant | world | seed | settings over quick | place (mean) | place (sample) | sum | anxiety | grid | "
             "sigma_g (MW) | train s | last 25 / best 25 episodes |", "|" + "---|" * 12]
    for r in rows:
        sums = r["episode_sums"]
        means = [sum(sums[i:i + 25]) / 25 for i in range(len(sums) - 24)]
        settings = ", ".join(f"{k}={v}" for k, v in r["overrides"].items()) or "-"
        m = r["mean"]
        lines.append(f"| {r['variant']} | {r['world']} | {r['seed']} | {r['algo']}: {settings} | "
                     f"{r['place_mean']:.3f} | {r['place_sample']:.3f} | {m['sum']:.1f} | {m['anxiety']:.1f} | "
                     f"{m['grid']:.1f} | "
                     f"{m['sigma_g_mw']:.4f} | {r['train_s']:.0f} | {means[-1]:.2f} / {max(means):.2f} |")
    return "\n".join(lines) + "\n"


def finished(out: Path) -> set[tuple[str, str, int]]:
    """(variant, world, seed) of every run in `out`."""
    if not out.exists():
        return set()
    return {(r["variant"], r["world"], r["seed"]) for r in map(json.loads, out.read_text().splitlines())}


def run_unless_done(out: Path, name: str, world: str, seed: int) -> dict[str, Any] | None:
    """run_one, unless another bench process has written the run to `out` since this one started."""
    return None if (name, world, seed) in finished(out) else run_one(name, world, seed)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--worlds", nargs="+", default=["paper"], choices=list(YARDSTICKS))
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", type=Path, default=ROOT / "results" / "variants" / "quick.jsonl")
    args = p.parse_args(argv)
    done = finished(args.out)
    todo = [(v, w, s) for s in args.seeds for w in args.worlds for v in args.variants if (v, w, s) not in done]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    made = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(run_unless_done, args.out, *job) for job in todo]
        for fut in futures:
            row = fut.result()
            if row is None:
                continue
            with open(args.out, "a") as f:  # one line per finished run: a stopped bench resumes
                f.write(json.dumps(row) + "\n")
            rows = [json.loads(line) for line in args.out.read_text().splitlines()]
            args.out.with_suffix(".md").write_text(markdown(rows))
            made.append({k: row[k] for k in ("variant", "world", "seed", "place_mean", "place_sample", "train_s")})
            print(json.dumps(made[-1]), flush=True)
    print(json.dumps({"runs": made}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
