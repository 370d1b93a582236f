"""Each default is stated once: a run setting's default is written in the run spec (the paper's values) or,
for the fleet and the prices, in the EV world's config, which the run spec takes it from; every component
config that holds a run setting takes its default from there, and each profile names only what it changes.

The test reads the configs' source: a field that holds a run setting must not give its default as a literal
of its own (a second statement of the value), and its default must equal the run spec's."""

from __future__ import annotations

import ast
import inspect
from typing import Any

import pytest

from client.agents.config import DDPGConfig, DiscreteSACConfig, SACConfig, TD3Config
from client.training import LoopConfig
from common import task
from common.ev_world.config import EVWorldConfig
from common.run_profiles import DEPARTURES, PROFILES, build_spec
from common.run_spec import WORLD_FROM_RUN, RunSpec, field_at
from grid.service_config import GridServiceConfig

RUN = RunSpec()
# A grid of no particular run (GridServiceConfig's None): not a run's setting, so not the run spec's default.
NO_PARTICULAR_RUN = {"run_episodes", "episodes_per_round", "resumed"}


def literal_defaults(cls: type) -> set[str]:
    """The fields `cls`'s own source gives a literal default (a number, text, True/False, or a tuple of them)."""
    tree = ast.parse(inspect.cleandoc("\n" + inspect.getsource(cls)))
    found = set()
    for node in tree.body[0].body:  # type: ignore[attr-defined]
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value is not None):
            continue
        value = node.value
        if isinstance(value, ast.Call) and getattr(value.func, "id", "") == "Field":
            given = value.args[:1] + [k.value for k in value.keywords if k.arg == "default"]
            if not given:
                continue
            value = given[0]
        if _is_literal(value):
            found.add(node.target.id)
    return found


def _is_literal(node: ast.AST) -> bool:
    if isinstance(node, ast.Constant):
        return node.value is not None  # None: unset, not a value
    if isinstance(node, ast.UnaryOp):
        return _is_literal(node.operand)
    if isinstance(node, ast.Tuple):
        return all(_is_literal(e) for e in node.elts)
    return False


def held_run_settings(cls: type) -> dict[str, Any]:
    """The run settings a component config holds (field -> the run spec's default of it)."""
    if cls is GridServiceConfig:
        mine = {k: v for k, v in task.grid_settings(RUN).items() if k not in NO_PARTICULAR_RUN}
        return {**mine, "case": RUN.world_config().fleet.case}
    if cls is LoopConfig:
        return task.loop_settings(RUN)
    shared = (set(cls.model_fields) & set(RunSpec.model_fields)) - {"algo"}
    out = {name: getattr(RUN, name) for name in shared}
    if "levels" in cls.model_fields:
        out["levels"] = RUN.levels()
    return out


@pytest.mark.parametrize("cls", [SACConfig, DiscreteSACConfig, DDPGConfig, TD3Config, LoopConfig, GridServiceConfig],
                         ids=lambda c: c.__name__)
def test_a_component_takes_each_run_settings_default_from_the_run_spec(cls: type) -> None:
    held = held_run_settings(cls)
    assert held, f"{cls.__name__} holds no run setting"
    ours = [c for c in cls.__mro__ if c.__module__.split(".")[0] in ("client", "common", "grid")]  # its bases too
    stated_again = sorted(set().union(*(literal_defaults(c) for c in ours)) & set(held))
    assert not stated_again, f"{cls.__name__} states the default of run settings {stated_again} again"
    built = cls()
    differ = {k: (getattr(built, k), v) for k, v in held.items() if getattr(built, k) != v}
    assert not differ, f"{cls.__name__}'s defaults differ from the run spec's: {differ}"


def test_the_run_spec_takes_the_fleets_and_the_prices_defaults_from_the_ev_world() -> None:
    """Every world field the run sets (WORLD_FROM_RUN): the run spec's default is the world's, not a literal of
    its own; the price folder's unset (None) is "" in the run config, which TOML writes without a null."""
    plain = EVWorldConfig()
    from_world = {}
    for path, key in WORLD_FROM_RUN.items():
        value = field_at(plain, path)
        from_world[key.replace("-", "_")] = "" if value is None else value
    assert set(from_world) == {"num_evs", "fleet_seed", "price_source", "price_dir", "observe_grid"}
    assert not (set(from_world) - {"price_dir"}) & literal_defaults(RunSpec), \
        "the run spec states a default the EV world states"
    assert {k: getattr(RUN, k) for k in from_world} == from_world


def test_the_run_specs_defaults_are_the_papers_and_each_profile_names_only_what_it_changes() -> None:
    assert PROFILES["paper"] == {} and build_spec("paper") == RUN
    assert (RUN.num_server_rounds, RUN.episodes_per_round, RUN.batch_size, RUN.gamma) == (6, 5000, 512, 0.99)
    for name, (base, own) in DEPARTURES.items():
        before = build_spec(base) if base is not None else RUN
        after = build_spec(name)
        same = [k for k in own if getattr(before, k) == getattr(after, k)]
        assert not same, f"profile {name} restates {base or 'the defaults'}'s {same}"


def test_the_check_finds_a_literal_default() -> None:
    class Doubled(LoopConfig):
        gamma: float = 0.99
        learning_starts: int = 512

    assert literal_defaults(Doubled) == {"gamma", "learning_starts"}
    assert literal_defaults(LoopConfig) & set(task.loop_settings(RUN)) == set()


def test_a_saved_run_that_lacks_a_setting_reads_as_it_ran() -> None:
    """A run-config.json, checkpoint or experiment file holds every setting its version had; one it lacks ran at
    the quick profile's value where quick sets it (the learning settings), else at the run spec's default."""
    from common.saved_run_config import saved_spec

    quick = build_spec("quick")
    saved = {k: v for k, v in quick.to_flower().items() if k not in ("gamma", "batch-size", "idle-band", "ev-phase")}
    read = saved_spec(saved)
    assert read == quick and (read.gamma, read.batch_size, read.idle_band) == (0.9, 128, 0.05)
    assert saved_spec({"num_evs": 4}).num_evs == 4  # field names too
    assert saved_spec({**saved, "fleet-seed": 3}).fleet_seed == 3
