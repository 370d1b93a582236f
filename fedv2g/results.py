"""Evaluation files: one layout for every file of evaluated policies, its writer, its reader, and where an
experiment (fedv2g.experiment) keeps them.

Every evaluation file (a run's `eval.json`, an experiment's `runs/references-seed<S>.json` and
`runs/clairvoyant.json`) is one JSON object, schema 1:

    {"schema": 1,
     "run": {"algo": "fedsac", "seed": 0, "train_s": 542.4},
     "policies": {"fedsac": {"days": 100, "first_day": "2021-07-01", ..., "sum": -377.5, ...},
                  "random": {...}}}

* `policies`: per policy name, its report: the fields of `client.evaluation.EvalReport` (as_dict), and
  where a writer adds them, `sigma_g_decline` (`fedv2g evaluate --against`: 1 - sigma_g / sigma_g of the
  sac run), `upper_bound_sum` and `sweeps` (the clairvoyant reference, fedv2g.clairvoyant).
* `run`: what the policies came from: a trained run's `algo` and `seed`, and an experiment run's
  training time `train_s` in seconds; a references file holds the `seed` of its random policy only, the
  clairvoyant file nothing (its test days do not depend on a seed).

`read_eval` reads schema 1 and the two layouts without a `schema` key that results/ holds as well:
flat, one report with the run's `algo`, `seed` and `train_s` beside its fields (an experiment run's
eval.json; clairvoyant.json, which has none of the three: its one policy takes the file's name), and
by policy, `{name: report}` (`fedv2g evaluate`'s eval.json, references-seed<S>.json).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.files import atomic_write

SCHEMA = 1
EVAL_FILE = "eval.json"
CLAIRVOYANT_FILE = "clairvoyant.json"
EXPERIMENT_FILE = "experiment.json"  # an experiment folder's settings (fedv2g.experiment)
RUN_KEYS = ("algo", "seed", "train_s")  # what a flat file holds about its run beside the report's fields


@dataclass
class EvalFile:
    """An evaluation file's contents: each policy's report, and the run they came from."""

    policies: dict[str, dict[str, Any]]
    run: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"schema": SCHEMA, "run": self.run, "policies": self.policies}


def write_eval(path: Path, policies: Mapping[str, Mapping[str, Any]], run: Mapping[str, Any] | None = None) -> Path:
    """Write an evaluation file (schema 1) in one step: a reader never sees half of it."""
    doc = EvalFile({name: dict(report) for name, report in policies.items()}, dict(run or {}))
    return atomic_write(path, json.dumps(doc.to_json(), indent=1))


def read_eval(path: Path) -> EvalFile:
    """An evaluation file of schema 1 or of either layout without a schema key (the module's docstring)."""
    path = Path(path)
    doc = json.loads(path.read_text())
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: not an evaluation file (a JSON object)")
    if "schema" in doc:
        if doc["schema"] != SCHEMA:
            raise ValueError(f"{path}: evaluation file schema {doc['schema']!r}; this version reads schema {SCHEMA}")
        return EvalFile(dict(doc["policies"]), dict(doc.get("run", {})))
    if all(isinstance(v, dict) for v in doc.values()):  # by policy
        return EvalFile(doc)
    run = {k: doc[k] for k in RUN_KEYS if k in doc}
    report = {k: v for k, v in doc.items() if k not in RUN_KEYS}
    return EvalFile({str(run.get("algo", path.stem)): report}, run)


def run_dir(out: Path, algo: str, seed: int) -> Path:
    """An experiment run's folder: checkpoints, metrics.csv, eval.json, g_test.json, trip.json."""
    return Path(out) / "runs" / f"{algo}-seed{seed}"


def references_path(out: Path, seed: int) -> Path:
    """The reference policies' evaluation for one seed."""
    return Path(out) / "runs" / f"references-seed{seed}.json"


def clairvoyant_path(out: Path) -> Path:
    return Path(out) / "runs" / CLAIRVOYANT_FILE
