"""The `flwr run --run-config` text of run settings: `key=value ...` pairs with TOML values, written and read
as Flower reads them."""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from typing import Any


def run_config_text(values: Mapping[str, Any]) -> str:
    """`key=value ...` in `flwr run --run-config` syntax: TOML values (strings quoted, booleans lower case;
    a string holding double quotes, such as JSON, as a literal string in single quotes)."""

    def toml(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            if '"' not in v:
                return f'"{v}"'
            if "'" in v:
                raise ValueError(f"run config value {v!r}: both kinds of quote cannot pass through --run-config")
            return f"'{v}'"
        return repr(v)

    return " ".join(f"{k}={toml(v)}" for k, v in values.items())


# A pair of `flwr run --run-config` text: Flower's own pattern (flwr.common.config.parse_config_args).
_PAIR = re.compile(r"(\S+?)=('[^']*'|\"[^\"]*\"|\S+)")


def parse_run_config_text(text: str) -> dict[str, Any]:
    """The pairs of `flwr run --run-config` text, read as Flower reads them (TOML values)."""
    pairs = _PAIR.findall(text)
    leftover = _PAIR.sub("", text).strip()
    if leftover:
        raise ValueError(f"run config text: {leftover[:80]!r} is not a key=value pair")
    try:
        return tomllib.loads("\n".join(f"{k} = {v}" for k, v in pairs))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"run config text: {exc}") from None
