"""Run settings of the local engine's earlier config layout ("train_config": rounds, a loop and an agent
section, a whole world that held the fleet and prices), as its format-1 checkpoints and earlier experiment
files hold them, read as run spec fields (common.run_spec.RunSpec)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from common.run_spec import WORLD_FROM_RUN, RunSpec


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
