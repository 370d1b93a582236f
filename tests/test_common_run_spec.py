"""The run specification (common.run_spec): one field per setting, and every field reaches every form of run.

Each test runs over all of RunSpec's fields, so a new field is covered by being declared: it must be an
option of the commands whose form reads it (`fedv2g train` for the local engine, `fedv2g launch`), a key
of pyproject's run config (what `flwr run .` and every Flower process read), survive the text a launcher
hands to the grid and to `flwr run --run-config` (fused into pyproject's table as Flower fuses it), and
appear in the run config compose gives the grid and the run.
"""

from __future__ import annotations

import re
import sys
import tomllib
from typing import Any

import pytest
from flwr.common.config import fuse_dicts
from repo_paths import REPO
from spec_helpers import other_value

from common.ev_world.config import EVWorldConfig
from common.run_config_text import parse_run_config_text
from common.run_options import spec_names, spec_options
from common.run_profiles import PROFILES, build_spec, pyproject_table
from common.run_spec import RunSpec, identity_keys, world_text
from fedv2g.cli import build_parser
from fedv2g.commands.launch import LAUNCH_SETTINGS

# Settings whose other value needs another setting beside it (the spec's cross-field checks).
NEEDS = {"episode_wire": {"episode_batching": True}}


def as_options(values: dict[str, Any]) -> list[str]:
    out: list[str] = []
    for name, value in values.items():
        flag = "--" + name.replace("_", "-")
        if isinstance(value, bool):
            out.append(flag if value else flag.replace("--", "--no-", 1))
        else:
            out += [flag, str(value)]
    return out


def test_pyproject_lists_every_setting_at_the_simulation_profile():
    table = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["flwr"]["app"]["config"]
    expected = build_spec("simulation").to_flower()
    assert list(table) == list(expected) and table == expected, "run: python -m common.run_profiles"
    assert tomllib.loads(pyproject_table())["tool"]["flwr"]["app"]["config"] == expected


@pytest.mark.parametrize(("command", "names"), [("train", spec_names("local")), ("launch", LAUNCH_SETTINGS)])
def test_every_setting_of_a_form_is_an_option_of_its_command(command, names):
    """Each field a form reads is an option named as the field, and what it gives is what the spec holds."""
    assert set(LAUNCH_SETTINGS) | {"grid_address", "grid_spawn", "grid_secret_file", "out_dir", "state_dir"} \
        == set(spec_names("distributed"))
    parser = build_parser()
    for name in names:
        values = {**NEEDS.get(name, {}), name: other_value(name)}
        args = parser.parse_args([command, *as_options(values)])
        given = spec_options(args, names)
        assert given == values, name
        assert getattr(RunSpec.model_validate(given), name) == getattr(RunSpec.model_validate(values), name), name


def test_the_older_spellings_are_aliases():
    parser = build_parser()
    args = parser.parse_args(["launch", "--evs", "4", "--rounds", "2", "--episodes", "3", "--deadline", "9"])
    assert spec_options(args, LAUNCH_SETTINGS) == {"num_evs": 4, "num_server_rounds": 2, "episodes_per_round": 3,
                                                   "slot_deadline_s": 9.0}
    assert parser.parse_args(["evaluate", "--checkpoint", "c.pt", "--days", "7"]).days == 7
    assert parser.parse_args(["evaluate", "--checkpoint", "c.pt", "--eval-days", "7"]).days == 7


def every_other_value() -> RunSpec:
    """A run whose every field differs from its default (observe-grid left out: it excludes episode batching)."""
    values = {name: other_value(name) for name in RunSpec.model_fields if name != "observe_grid"}
    return RunSpec.model_validate(values)


def test_every_setting_reaches_a_distributed_runs_processes_through_flowers_run_config():
    """A launcher hands the whole run as `--run-config` text to the grid and to `flwr run`; Flower fuses it
    into pyproject's table (refusing a key pyproject lacks) and every process reads the result."""
    run = every_other_value()
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["flwr"]["app"]["config"]
    fused = fuse_dicts(pyproject, parse_run_config_text(run.to_text()), check_keys=True)
    assert RunSpec.from_flower(fused) == run
    assert RunSpec.from_text(run.to_text()) == run


def test_compose_hands_every_setting_to_the_grid_and_the_run(monkeypatch):
    """The compose stack's run config (the grid's and the run's): every key, each overridable by FEDV2G_<KEY>."""
    monkeypatch.syspath_prepend(str(REPO / "deploy"))
    import compose

    text = compose.run_config(3, compose.run_defaults())
    keys = [k for k, _ in re.findall(r"(\S+?)=(\S+)", text)]
    assert keys and sorted(keys) == sorted(RunSpec().to_flower())
    for key in compose.run_defaults():
        assert f"${{{compose.env_var(key)}:-" in text, key
    defaults = re.sub(r"\$\{FEDV2G_[A-Z_]+:-([^}]*)\}", r"\1", text)  # what `docker compose up` substitutes
    run = RunSpec.from_text(defaults)
    assert run.num_evs == 3 and run.to_flower() == {**build_spec("simulation").to_flower(),
                                                    **{k: v for k, v in run.to_flower().items()
                                                       if k in compose.FIXED_KEYS}}
    sys.modules.pop("compose")


def test_a_world_of_single_readings_travels_as_json_text():
    world = EVWorldConfig.model_validate({"preset": "alternative", "battery": {"min_rate": 0.0}})
    run = RunSpec(world=world, num_evs=2)
    assert world_text(run.world).startswith("{") and "world='{" in run.to_text()  # a TOML literal string
    assert RunSpec.from_text(run.to_text()).world == world
    assert world_text(RunSpec(world="table-i").world) == "table-i"


@pytest.mark.parametrize(("world", "key"), [({"fleet": {"num_evs": 4}}, "num-evs"),
                                             ({"prices": {"source": "synthetic"}}, "price-source"),
                                             ({"prices": {"dir": "/srv/prices"}}, "price-dir"),
                                             ({"observe_grid": True}, "observe-grid")])
def test_a_world_may_not_set_what_the_run_sets(world, key):
    with pytest.raises(ValueError, match=f"the run's {key} sets it"):
        RunSpec(world=world)


def test_a_resumed_run_keeps_the_identity_fields_and_may_change_the_others():
    first = RunSpec()
    saved = first.to_flower()
    for name in RunSpec.model_fields:
        if name == "observe_grid":
            continue
        changed = RunSpec.model_validate({**NEEDS.get(name, {}), name: other_value(name)})
        conflicts = changed.resume_conflicts(saved)
        key = name.replace("_", "-")
        assert (any(c.startswith(f"{key} =") for c in conflicts)) == (key in identity_keys()), name
    assert "num-server-rounds" not in identity_keys() and "algo" in identity_keys()


def test_a_run_saved_with_a_world_of_older_field_names_resumes_as_the_same_run(tmp_path):
    """run-config.json of a run whose world (JSON text) named the fleet size `n_evs` and the price folder
    `data_dir`, as older versions wrote them: read as the same run, and its resume is no conflict."""
    import json

    from common.run_spec import RUN_CONFIG_FILE
    from common.saved_run_config import check_resume, saved_spec

    run = RunSpec(world={"preset": "alternative", "battery": {"min_rate": 0.0}}, num_evs=3)
    world = run.world.model_dump(mode="json")
    world["fleet"]["n_evs"] = world["fleet"].pop("num_evs")
    world["prices"]["data_dir"] = world["prices"].pop("dir")
    (tmp_path / RUN_CONFIG_FILE).write_text(json.dumps({**run.to_flower(), "world": json.dumps(world)}))
    assert saved_spec(json.loads((tmp_path / RUN_CONFIG_FILE).read_text())) == run
    check_resume(run, tmp_path)
    with pytest.raises(ValueError, match="world = "):
        check_resume(run.model_copy(update={"world": EVWorldConfig(preset="alternative")}), tmp_path)


def test_profiles_are_valid_runs():
    for name in PROFILES:
        build_spec(name)
    with pytest.raises(ValueError, match="unknown profile 'huge'"):
        build_spec("huge")
