"""The app folder a launch hands to `flwr run`: the files of the project that Flower's app bundle (FAB) holds,
linked into a folder of their own.

`flwr run DIR` builds its FAB by listing every file under DIR and resolving each path before it applies
.gitignore, so a checkout with its virtual environment inside (58,000 files, torch's among them) costs
about 9 s of CPU per launch for a bundle of 450 files (`python -m bench.app_bundle` measures both). This
walk leaves out the folders .gitignore ignores (a file under an ignored folder is never in the bundle),
keeps the files Flower's own rules keep (flwr.cli.build: its publish and FAB patterns, the project's
[tool.flwr.app] ones included), and links them into `dest`; the FAB Flower builds from there is the one
it builds from the checkout, byte for byte (test_fedv2g_app_bundle).
"""

from __future__ import annotations

import os
import shutil
import tomllib
from pathlib import Path

APP_FOLDER = "app"  # inside a launch's folder


def app_files(root: Path) -> dict[str, Path]:
    """The files under `root` outside the folders its .gitignore ignores (and outside .git), by relative
    POSIX path; symlinks and paths that resolve outside `root` left out, as Flower does."""
    from flwr.cli.utils import build_pathspec, load_gitignore_patterns

    root = root.resolve()
    ignore = root / ".gitignore"
    spec = build_pathspec(load_gitignore_patterns(ignore.read_bytes() if ignore.exists() else b""))
    files: dict[str, Path] = {}
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        here = Path(dirpath)
        rel = here.relative_to(root).as_posix()
        dirnames[:] = [d for d in dirnames if d != ".git"
                       and not spec.match_file(f"{d}/" if rel == "." else f"{rel}/{d}/")]
        for name in filenames:
            path = here / name
            if path.is_symlink() or not path.resolve().is_relative_to(root):
                continue
            files[path.relative_to(root).as_posix()] = path
    return files


def bundled(root: Path) -> dict[str, Path]:
    """The files of `root` that Flower's FAB of it holds (its pyproject.toml and .gitignore too)."""
    from flwr.cli.build import get_filtered_fab_paths
    from flwr.cli.utils import filter_paths_for_publish

    files = filter_paths_for_publish(app_files(root))
    config = tomllib.loads((root / "pyproject.toml").read_text())
    keep = set(get_filtered_fab_paths(files, config)) | {"pyproject.toml", ".gitignore"}
    return {rel: path for rel, path in files.items() if rel in keep}


def stage_app(root: Path, dest: Path) -> Path:
    """`dest`, emptied, holding the bundled files of `root` (hard links where the file system allows,
    copies elsewhere, with their times): the folder to give `flwr run`."""
    if dest.exists():
        shutil.rmtree(dest)
    for rel, path in bundled(root).items():
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(path, target)
        except OSError:
            shutil.copy2(path, target)
    return dest
