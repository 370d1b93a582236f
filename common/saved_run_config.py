"""A saved run's settings read as a run (common.run_spec.RunSpec): run-config.json, checkpoints and experiment
files, in this layout or the local engine's earlier one ("train_config": rounds, a loop and an agent section, a
whole world that held the fleet and prices; format-1 checkpoints and earlier experiment files), and the check
that a resumed run keeps what the saved one computed (`check_resume`)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common.ev_world.config import EVWorldConfig, world_fields
from common.run_profiles import build_spec
from common.run_spec import RUN_CONFIG_FILE, WORLD_FROM_RUN, RunSpec, run_key, world_text

# World fields that the earlier layout's saved worlds name otherwise: (section, the saved key, the field).
OLD_WORLD_KEYS = (("fleet", "n_evs", "num_evs"), ("prices", "data_dir", "dir"))


def saved_run_config(saved: Mapping[str, Any]) -> dict[str, Any]:
    """A saved run's run config (run-config keys or field names), whole: a key the file lacks was not written
    by the version that ran it, which ran it at the quick profile's value (the learning settings quick sets) or
    at the run spec's default (any other). Its world is in the text the run spec writes for it (`canonical_world`)."""
    out = {**build_spec("quick").to_flower(), **{run_key(k): v for k, v in saved.items()}}
    out["world"] = canonical_world(out["world"])
    return out


def canonical_world(world: Any) -> Any:
    """A saved run config's `world` in the text common.run_spec.world_text writes for it: its fields read under
    their aliases too (`n_evs`, `data_dir`), and a field it lacks at its default (as `saved_run_config` reads a
    missing key), so that one world compares equal however its text was written. A value that is not a valid
    world is left as it is, for the run spec's check to name."""
    if not isinstance(world, str):
        return world
    try:
        return world_text(EVWorldConfig.model_validate(world_fields(world)))
    except ValueError:
        return world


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
        for section, old_key, key in OLD_WORLD_KEYS:
            if old_key in world.get(section, {}):
                world[section][key] = world[section].pop(old_key)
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
