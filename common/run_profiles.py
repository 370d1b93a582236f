"""The named runs (`PROFILES`): overrides of the run spec's defaults (common.run_spec.RunSpec: the paper's
settings), each profile written as its departures from another (`DEPARTURES`), and a profile's run
(`build_spec`). `python -m common.run_profiles` prints pyproject's `[tool.flwr.app.config]`, the `simulation`
profile's every setting."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import ValidationError

from common.run_spec import RunSpec, run_key

# The settings a policy head (common.algorithms.head) learns with, over any budget: `quick-discrete` is quick with
# the discrete head's, and the studies (`fedv2g experiment run`) run every algorithm of a head with its own. The
# discrete head's learned reward is scaled by 0.1 so that the temperature keeps the policy stochastic, each EV has its
# own phase in its state, and the policy is tested by its seeded draws (docs/modeling-choices.md, "The discrete head,
# priors and a fleet out of lockstep, measured"). One torch thread: these small networks gain nothing from a second
# one on 2 cores, and the run computes the same numbers on a machine of any core count.
HEAD_TUNING: dict[str, dict[str, Any]] = {
    "discrete": {"reward_scale": 0.1, "ev_phase": True, "test_action": "sample", "torch_threads": 1},
}

# The quick budget's learning: about 3 minutes on 2 CPU cores with its evaluation. Every departure from the paper's
# settings (the run spec's defaults) is measured in docs/modeling-choices.md ("Learning on the quick budget").
QUICK: dict[str, Any] = {"num_server_rounds": 3, "episodes_per_round": 40, "gradient_steps": 12, "learning_starts": 128,
                         "batch_size": 128, "init_alpha": 0.02, "gamma": 0.9, "idle_band": 0.05}

# The named runs, each as (the profile it departs from, None for the run spec's defaults; its departures, field
# names), each departure written once (tests/test_common_defaults.py checks that none repeats its base's value).
DEPARTURES: dict[str, tuple[str | None, dict[str, Any]]] = {
    "quick": (None, QUICK),
    # The README's main job: quick's budget with the discrete head's tuning (fedsac-discrete).
    "quick-discrete": ("quick", HEAD_TUNING["discrete"]),
    # The paper's budget and agent (§IV.B, Table II): the run spec's defaults, 6 rounds x 5000 episodes.
    "paper": (None, {}),
    # `flwr run .` in Flower's Simulation Engine (pyproject's [tool.flwr.app.config]): the ServerApp spawns the grid.
    "simulation": ("quick", {"episodes_per_round": 4, "grid_spawn": True}),
    # `fedv2g launch` on one machine: 3 EVs, 2 rounds of 4 episodes, so that each EV's warm-up ends in round 1.
    "launch": ("quick", {"num_evs": 3, "num_server_rounds": 2, "episodes_per_round": 4}),
    # The studies (`fedv2g experiment run`): quick's learning over the paper's six federated rounds, in the default
    # world (one simulation carried from day to day) and in the table-i world (every day afresh at 00:00).
    "study": ("quick", {"num_server_rounds": 6, "episodes_per_round": 50}),
    "study-table-i": ("study", {"world": "table-i"}),
    # The tests' experiment: 4 EVs, two episodes, three test days.
    "tiny": ("quick", {"num_server_rounds": 2, "episodes_per_round": 1, "eval_days": 3, "num_evs": 4, "batch_size": 16,
                       "learning_starts": 24, "gradient_steps": 2}),
}


def profile_overrides(name: str) -> dict[str, Any]:
    """A profile's every override of the run spec's defaults: its base's, then its own departures."""
    base, own = DEPARTURES[name]
    return {**(profile_overrides(base) if base is not None else {}), **own}


PROFILES: dict[str, dict[str, Any]] = {name: profile_overrides(name) for name in DEPARTURES}


def build_spec(profile: str = "quick", overrides: Mapping[str, Any] | None = None) -> RunSpec:
    """The run of a profile with `overrides` (field names or run-config keys); ValueError naming a bad one."""
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")
    # by run-config key, so that an error names the setting as the user gave it (batch-size)
    data = {run_key(k): v for k, v in {**PROFILES[profile], **{k.replace("-", "_"): v
                                                               for k, v in (overrides or {}).items()}}.items()}
    try:
        return RunSpec.model_validate(data)
    except ValidationError as exc:
        raise ValueError(f"run spec: {exc}") from None


def pyproject_table(profile: str = "simulation") -> str:
    """pyproject's `[tool.flwr.app.config]`: every setting of `profile` (Flower's run config must list each
    key a `--run-config` may set). `python -m common.run_profiles` prints it."""
    import tomli_w  # flwr's own dependency

    return "[tool.flwr.app.config]\n" + tomli_w.dumps(build_spec(profile).to_flower())


if __name__ == "__main__":
    print(pyproject_table(), end="")

