"""Table I over seeds (§IV.E): the finished runs and references of an experiment (fedv2g.experiment),
summarised and written as table.md and table.json.

The table gives mean ± 95 % confidence interval over seeds (Student's t with n - 1 degrees of freedom)
for every reward component and sigma_g, sigma_g's decline against SAC without the grid reward of the
same head (`sac`, `sac-discrete`; Table I (b)), Welch's t test of each federated learner against the same
learner without federation on the seeds' test sums (FEDERATED_PAIRS; two-sided p, and one-sided for
federated >= not), each row's place between the random fleet (0) and the clairvoyant schedule (1) with its
value per seed, and the sum per EV and test day with the seed-days pooled (IQM and mean, stratified
bootstrap intervals). Each row names its policy head and test action (`row_kind`): a trained policy's
row tested by its mean action and, as `<algo>:sample`, by its seeded draws. The paper's own numbers
(PAPER_TABLE_I) stand beside them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from client.evaluation import REFERENCES, sigma_g_decline
from common.algorithms import ALGORITHMS, head
from common.files import atomic_write
from common.stats import iqm, mean_ci, stratified_bootstrap
from fedv2g.results import EVAL_FILE, clairvoyant_path, read_eval

COMPONENTS = ("sum", "power", "anxiety", "grid", "sigma_g_mw")
# The paper's Table I: (a) sum, power, anxiety, grid; (b) sigma_g in 1e-2 (of its own unit) and decline.
PAPER_TABLE_I = {
    "ddpg-marl": {"sum": -5855, "power": -211, "anxiety": -4136, "grid": -1508, "sigma_g": 12.41, "decline": 75.96},
    "td3-marl": {"sum": -4763, "power": 396, "anxiety": -3698, "grid": -1461, "sigma_g": 12.29, "decline": 76.2},
    "sac-marl": {"sum": -4412, "power": 519, "anxiety": -3790, "grid": -1141, "sigma_g": 9.19, "decline": 82.2},
    "fedsac": {"sum": -3720, "power": 550, "anxiety": -3227, "grid": -1043, "sigma_g": 8.63, "decline": 83.28},
    "sac": {"sigma_g": 51.63, "decline": 0.0},
}


def collect(out: Path) -> list[dict[str, Any]]:
    """One row per (algorithm, seed): every finished run's evaluation, the references (REFERENCES) as
    algorithms of their own names, and the clairvoyant reference as seed 0 (its test world is the same for
    every seed). A row is the policy's report with its run's fields (algo, seed, train_s) beside it."""
    runs = Path(out) / "runs"
    rows = []
    for p in sorted(runs.glob(f"*/{EVAL_FILE}")):
        found = read_eval(p)
        rows += [{**report, **found.run, "algo": name} for name, report in found.policies.items()]
    for p in sorted(runs.glob("references-seed*.json")):
        seed = int(p.stem.rsplit("seed", 1)[1])
        rows += [{**r, "algo": name, "seed": seed} for name, r in read_eval(p).policies.items()]
    clairvoyant = clairvoyant_path(out)
    if clairvoyant.exists():
        rows.append({**read_eval(clairvoyant).policies["clairvoyant"], "algo": "clairvoyant", "seed": 0})
    return rows


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per algorithm: mean and CI of each component over seeds, sigma_g's decline against sac, Welch's test."""
    from scipy import stats

    by: dict[str, dict[int, dict[str, Any]]] = {}
    for r in rows:
        by.setdefault(r["algo"], {})[int(r["seed"])] = r
    table: dict[str, Any] = {}
    for algo, runs in by.items():
        seeds = sorted(runs)
        entry: dict[str, Any] = {"seeds": seeds, **row_kind(algo)}
        for k in COMPONENTS:
            m, h = mean_ci([runs[s][k] for s in seeds])
            entry[k] = {"mean": m, "ci95": h}
        sac = by.get(no_grid_twin(algo, by), {})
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
                values = [place(runs[s]["sum"], random[s]["sum"], ref["sum"]) for s in paired]
                m, h = mean_ci(values)
                table[algo]["place"] = {"mean": m, "ci95": h, "seeds": paired, "values": values}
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
    tests = []
    for fed, alone in FEDERATED_PAIRS:
        for suffix in ("", SAMPLED):
            a_runs, b_runs = by.get(fed + suffix, {}), by.get(alone + suffix, {})
            if len(a_runs) >= 2 and len(b_runs) >= 2:
                a, b = [r["sum"] for r in a_runs.values()], [r["sum"] for r in b_runs.values()]
                t, p = stats.ttest_ind(a, b, equal_var=False)
                # one-sided: the federated fleet's sum at least the other's (H1: greater), as the paper claims
                p_greater = float(stats.ttest_ind(a, b, equal_var=False, alternative="greater").pvalue)
                tests.append({"test": f"Welch's t on the seeds' test sums, {fed + suffix} vs {alone + suffix}",
                              "t": float(t), "p": float(p), "p_greater": p_greater, "n": [len(a), len(b)]})
    first = next((t for t in tests if t["test"].endswith("fedsac vs sac-marl")), None)
    return {"algorithms": table, "fedsac_vs_sac_marl": first, "federated_vs_not": tests}


# Each federated algorithm and the same learner without federation, for Welch's test.
FEDERATED_PAIRS = (("fedsac", "sac-marl"), ("fedsac-discrete", "sac-marl-discrete"),
                   ("fedsac-discrete-per", "sac-marl-discrete"))
SAMPLED = ":sample"  # a row of a trained policy tested by seeded draws (RunSpec.test_action 'sample')


def row_kind(name: str) -> dict[str, str]:
    """A table row's policy head (the algorithm's, common.algorithms.head; a hand-written reference's 'rule',
    the clairvoyant's 'plan') and its test action: 'mean', 'sample' (a `:sample` row), or the reference's own."""
    base = name.removesuffix(SAMPLED)
    if base in ALGORITHMS:
        return {"head": head(base), "test_action": "sample" if name.endswith(SAMPLED) else "mean"}
    if base == "clairvoyant":
        return {"head": "plan", "test_action": "schedule"}
    return {"head": "rule", "test_action": "random draws" if base in ("random", "spread") else "rule"}


def no_grid_twin(name: str, by: dict[str, Any]) -> str:
    """The row Table I (b)'s decline compares with: SAC without the grid reward of the same head (and the
    same test action where that row exists)."""
    twin = "sac-discrete" if head_of(name) == "discrete" else "sac"
    sampled = twin + SAMPLED
    return sampled if name.endswith(SAMPLED) and sampled in by else twin


def head_of(name: str) -> str:
    return row_kind(name)["head"]


# The learned rows in table order, each followed by its sampled test's row; then the references.
LEARNED_ORDER = ("fedsac-discrete", "fedsac-discrete-per", "sac-marl-discrete", "sac-discrete", "fedsac", "fedsac-per",
                 "sac-marl", "td3-marl", "ddpg-marl", "sac")
ORDER = (*(row for a in LEARNED_ORDER for row in (a, a + SAMPLED)), *REFERENCES, "clairvoyant")


def markdown(summary: dict[str, Any]) -> str:
    """Table I (a), (b) and the per-day table (c) of a summary (summarise), the paper's numbers beside."""
    algos = sorted(summary["algorithms"], key=lambda a: ORDER.index(a) if a in ORDER else len(ORDER))

    def cell(e: dict[str, float], fmt: str = ".1f") -> str:
        return f"{e['mean']:{fmt}} ± {e['ci95']:{fmt}}" if not math.isnan(e["ci95"]) else f"{e['mean']:{fmt}}"

    lines = ["(a) Cumulative test rewards per EV (mean ± 95 % CI over seeds; the paper's Table I in brackets); "
             "place: the test sum between the random fleet (0) and the clairvoyant schedule (1)", "",
             "| | head | test action | seeds | sum | power | anxiety | grid | place | place per seed |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for a in algos:
        e, p = summary["algorithms"][a], PAPER_TABLE_I.get(a, {})
        kind = row_kind(a)
        paper = {k: f" ({p[k]})" if k in p else "" for k in ("sum", "power", "anxiety", "grid")}
        where = cell(e["place"], ".3f") if "place" in e else ""
        each = ", ".join(f"{v:.3f}" for v in e["place"].get("values", [])) if "place" in e else ""
        lines.append(f"| {a} | {kind['head']} | {kind['test_action']} | {len(e['seeds'])} | "
                     + " | ".join(cell(e[k]) + paper[k] for k in ("sum", "power", "anxiety", "grid"))
                     + f" | {where} | {each} |")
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
    first = summary["fedsac_vs_sac_marl"]
    tests = summary.get("federated_vs_not") or ([first] if first else [])
    if tests:
        lines.append("")
    for test in tests:
        greater = f", one-sided p (federated greater) = {test['p_greater']:.3g}" if "p_greater" in test else ""
        lines.append(f"{test['test']}: t = {test['t']:.2f}, p = {test['p']:.3g}{greater} "
                     f"(n = {test['n'][0]}, {test['n'][1]}).")
    return "\n".join(lines)


def write_tables(out: Path) -> tuple[Path, Path]:
    """table.md (markdown) and table.json (summarise) in `out`, from the evaluations collected there."""
    summary = summarise(collect(out))
    md, js = Path(out) / "table.md", Path(out) / "table.json"
    atomic_write(md, markdown(summary) + "\n")
    atomic_write(js, json.dumps(summary, indent=1))
    return md, js

