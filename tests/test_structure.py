"""The code's shape: modules small enough to read, no import circle, and imports only down the layers
(common; the grid; the EV client and the server; the commands and the deployment), read from the source
with `ast` (every import, a function's and a TYPE_CHECKING block's included)."""

from __future__ import annotations

import ast
from pathlib import Path

from repo_paths import REPO

PACKAGES = ("common", "grid", "client", "server", "deploy", "fedv2g")
# what each package may import of the others: nothing runs back up
MAY_IMPORT = {"common": set(), "grid": {"common"}, "client": {"common", "grid"}, "server": {"common", "grid"},
              "deploy": {"common", "grid"}, "fedv2g": {"common", "grid", "client", "server"}}
MAX_LINES = 400
GENERATED = ("common/proto/",)  # protoc's output


def modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            rel = path.relative_to(REPO)
            if str(rel).startswith(GENERATED):
                continue
            name = ".".join(rel.with_suffix("").parts)
            found[name.removesuffix(".__init__")] = path
    return found


def imports(path: Path, known: dict[str, Path]) -> set[str]:
    """The project modules `path` imports, anywhere in it."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                full = f"{node.module}.{alias.name}"
                if full in known:
                    out.add(full)
                elif node.module in known:
                    out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names if alias.name in known)
    return out


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(path, known) - {name} for name, path in known.items()}


def test_no_module_is_over_400_lines_outside_bench_and_tests():
    long = {name: n for name, path in modules().items() if (n := len(path.read_text().splitlines())) > MAX_LINES}
    assert long == {}


def test_no_two_modules_import_each_other_however_far_round():
    g = graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in g:
        if v not in index:
            visit(v)
    assert circles == []


def test_imports_go_only_down_the_layers():
    up = sorted(f"{m} imports {d}" for m, ds in graph().items() for d in ds
                if d.split(".")[0] != m.split(".")[0] and d.split(".")[0] not in MAY_IMPORT[m.split(".")[0]])
    assert up == []


def test_the_checks_see_the_project():
    g = graph()
    assert {"grid.clock", "common.run_spec", "client.training", "server.server_app"} <= set(g)
    assert "grid.membership" in g["grid.clock"]
