"""Values the run-spec tests give the settings: for each field of RunSpec, a valid one other than its default."""

from __future__ import annotations

import typing
from typing import Any, Literal

from common.run_spec import RunSpec


def other_value(name: str) -> Any:
    """A valid value of field `name` other than its default."""
    f = RunSpec.model_fields[name]
    default = f.default
    if name == "world":
        return "table-i"
    if name == "device":
        return "cuda"
    if name == "algo":
        return "sac"
    if name == "action_levels":
        return "-0.2 0 0.25 0.5 1"
    if typing.get_origin(f.annotation) is Literal:
        return next(c for c in typing.get_args(f.annotation) if c != default)
    if f.annotation is bool:
        return not default
    if f.annotation is int:
        return default + 1
    if f.annotation is float:
        return default / 2 if default else 0.125
    return f"/some/{name}"
