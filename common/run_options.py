"""Command-line options of the run spec's fields (`fedv2g train`, `fedv2g launch`, `fedv2g grid serve`):
`--num-evs` for `num_evs`, the field's older spellings beside it, its description as help."""

from __future__ import annotations

import argparse
import types
import typing
from typing import Any, Literal

from common.run_spec import RunSpec, run_key, world_text


def spec_names(form: Literal["distributed", "local"]) -> tuple[str, ...]:
    """The fields a form of run reads: those of any form and its own."""
    return tuple(name for name, f in RunSpec.model_fields.items()
                 if (f.json_schema_extra or {}).get("form") in ("any", form))  # type: ignore[union-attr]


def add_spec_options(parser: argparse.ArgumentParser, names: tuple[str, ...] | None = None) -> None:
    """One option per RunSpec field (all, or `names`): `--num-evs` for num_evs, the field's aliases beside
    it, its description as help. Every option defaults to None, so that only what is given overrides."""
    group = parser.add_argument_group("run settings (common.run_spec.RunSpec; pyproject's [tool.flwr.app.config])")
    for name, f in RunSpec.model_fields.items():
        if names is not None and name not in names:
            continue
        extra: dict[str, Any] = f.json_schema_extra or {}  # type: ignore[assignment]
        flags = [f"--{run_key(name)}", *extra.get("aliases", [])]
        default = world_text(f.default) if name == "world" else f.default
        help_text = f"{f.description} (default {default!r})".replace("%", "%%")
        kind, choices = _option_type(f.annotation)
        if kind is bool:
            group.add_argument(*flags, dest=name, action=argparse.BooleanOptionalAction, default=None,
                               help=help_text)
        else:
            group.add_argument(*flags, dest=name, type=kind, choices=choices, default=None, help=help_text)


def _option_type(annotation: Any) -> tuple[type, tuple[Any, ...] | None]:
    if typing.get_origin(annotation) is Literal:
        return str, typing.get_args(annotation)
    if annotation in (bool, int, float):
        return annotation, None
    if isinstance(annotation, types.UnionType):
        raise TypeError(f"no option type for {annotation}")
    return str, None  # str, and the world (a preset or JSON text)


def spec_options(args: argparse.Namespace, names: tuple[str, ...] | None = None) -> dict[str, Any]:
    """The RunSpec fields given on the command line (those `add_spec_options` added)."""
    fields = RunSpec.model_fields if names is None else names
    return {name: getattr(args, name) for name in fields if getattr(args, name, None) is not None}
