"""fedv2g.app_bundle: the app folder a launch gives `flwr run` bundles to the checkout's FAB, byte for byte,
without the checkout's ignored folders (its virtual environment, runs)."""

from __future__ import annotations

from flwr.cli.build import build_fab_from_disk
from repo_paths import REPO

from fedv2g.app_bundle import app_files, stage_app


def test_the_staged_app_folder_bundles_to_the_checkouts_fab(tmp_path):
    app = stage_app(REPO, tmp_path / "app")
    assert (app / "pyproject.toml").exists() and (app / "server" / "server_app.py").exists()
    assert not (app / ".venv").exists() and not (app / "tests" / "test_fedv2g_app_bundle.py").exists()
    assert build_fab_from_disk(app) == build_fab_from_disk(REPO)
    stage_app(REPO, app)  # staged again over itself: emptied first
    assert build_fab_from_disk(app) == build_fab_from_disk(REPO)


def test_ignored_folders_are_not_walked(tmp_path):
    (tmp_path / ".gitignore").write_text("runs/\n*.pyc\n!/results/**/runs/\n")
    for rel in ("pkg/a.py", "runs/x/b.py", "results/study/runs/c.json", "pkg/d.pyc", ".git/config"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("x")
    assert sorted(app_files(tmp_path)) == [".gitignore", "pkg/a.py", "pkg/d.pyc", "results/study/runs/c.json"]
