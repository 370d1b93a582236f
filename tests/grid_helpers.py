"""Helpers for grid tests: edited copies of MATPOWER case files."""

from __future__ import annotations

import re
from pathlib import Path

from grid.physics.cases import matpower_data_dir


def edited_case(tmp_path: Path, base: str, name: str, edit) -> Path:
    """Write `base`'s .m file, changed by `edit(text) -> text`, as tmp_path/name.m."""
    text = (matpower_data_dir() / f"{base}.m").read_text()
    text = text.replace(f"function mpc = {base}", f"function mpc = {name}")
    path = tmp_path / f"{name}.m"
    path.write_text(edit(text))
    return path


def add_branch_row(text: str, row: str) -> str:
    return re.sub(r"(mpc\.branch = \[[^\n]*\n)", lambda m: m.group(1) + "\t" + row + "\n", text, count=1)


def set_branch_field(text: str, f_bus: int, t_bus: int, column: int, value: float) -> str:
    def fix(m: re.Match[str]) -> str:
        cols = m.group(0).strip().rstrip(";").split()
        cols[column] = repr(value)
        return "\t" + "\t".join(cols) + ";"

    return re.sub(rf"^\s*{f_bus}\s+{t_bus}\s[^\n]*;", fix, text, count=1, flags=re.M)


def set_bus_field(text: str, bus: int, column: int, value: float) -> str:
    def fix(m: re.Match[str]) -> str:
        cols = m.group(0).strip().rstrip(";").split()
        cols[column] = repr(value)
        return "\t" + "\t".join(cols) + ";"

    block = text.index("mpc.bus = [")
    head, tail = text[:block], text[block:]
    return head + re.sub(rf"^\s*{bus}\s+[123]\s[^\n]*;", fix, tail, count=1, flags=re.M)
