"""A saved run's settings read as a run (common.run_spec.RunSpec): run-config.json, checkpoints and experiment
files, in this layout or the local engine's earlier one ("train_config": rounds, a loop and an agent section, a
whole world that held the fleet and prices; format-1 checkpoints and earlier experiment files), and the check
that a resumed run keeps what the saved one computed (`check_resume`)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common.run_profiles import build_spec
from common.run_spec import RUN_CONFIG_FILE, WORLD_FROM_RUN, RunSpec, run_key


def saved_run_config(saved: Mapping[str, Any]) -> dict[str, Any]:
    """A saved run's run config (run-config keys or field names), whole: a key the file lacks was not written
    by the version that ran it, which ran it at the quick profile's value (the learning settings quick sets) or
    at the run spec's default (any other)."""
    return {**build_spec("quick").to_flower(), **{run_key(k): v for k, v in saved.items()}}


def saved_spec(saved: Mapping[str, Any]) -> RunSpec:
    """The run a saved run config records (`saved_run_config`); ValueError naming what is wrong."""
    return RunSpec.from_flower(saved_run_config(saved))


def check_resume(spec: RunSpec, out_dir: Path) -> None:
    """ValueError naming each identity field in which `spec` differs from the run recorded in `out_dir`."""
    path = Path(out_dir) / RUN_CONFIG_FILE
    if not path.exists():
        return
    conflicts = spec.resume_conflicts(saved_run_config(json.loads(path.read_text())))
    if conflicts:
        raise ValueError(f"resume of the run in {out_dir} with other settings: " + "; ".join(conflicts))


def from_train_config(old: Mapping[str, Any]) -> dict[str, Any]:
    """RunSpec fields of the local engine's earlier config layout (its checkpoints' and experiment files'
    "train_config": rounds, a loop and an agent section, a whole world that held the fleet and prices);
    agent fields that are not run settings are left out. A mapping without those sections is returned as is."""
    if not {"rounds", "loop", "agent"} & set(old):
        return dict(old)
    rest = {k: v for k, v in old.items() if k not in ("rounds", "loop", "agent", "world")}
    out: dict[str, Any] = {**rest, **({"num_server_rounds": old["rounds"]} if "rounds" in old else {})}
    out.update({"gradient_steps" if k == "gradient_steps_per_episode" else k: v
                for k, v in old.get("loop", {}).items()})
    out.update({k: v for k, v in old.get("agent", {}).items() if k in RunSpec.model_fields and k != "algo"})
    world = old.get("world")
    if isinstance(world, Mapping):
        world = json.loads(json.dumps(world))
        if "n_evs" in world.get("fleet", {}):  # the fleet size's key in that layout
            world["fleet"]["num_evs"] = world["fleet"].pop("n_evs")
        for path, key in WORLD_FROM_RUN.items():
            *parents, leaf = path
            section = world
            for name in parents:
                section = section.get(name, {})
            if leaf in section:
                value = section.pop(leaf)
                out[key.replace("-", "_")] = "" if value is None and key == "price-dir" else value
    if world is not None:
        out["world"] = world
    return out
