"""deploy/credentials.py, the compose stack's credentials service: made once, kept on a re-run, and a file it
would have to replace refused and left as it is."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EVS = 2


def credentials(root: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    dirs = {name: root / name for name in ("ca", "ca-key", "grid", "superlink", "keys", "evs")}
    for d in dirs.values():
        d.mkdir(parents=True, exist_ok=True)
    for k in range(EVS):
        (dirs["evs"] / f"ev-{k}").mkdir(exist_ok=True)
    args = [f"--{name}-dir={d}" for name, d in dirs.items()]
    return subprocess.run([sys.executable, str(REPO / "deploy" / "credentials.py"), "--num-evs", str(EVS), *args,
                           *extra], capture_output=True, text=True, timeout=60)


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_rerun_keeps_every_credential(tmp_path: Path) -> None:
    done = credentials(tmp_path)
    assert done.returncode == 0, done.stderr
    made = files(tmp_path)
    assert {"ca/ca.pem", "ca-key/ca.key", "grid/grid.secret", "grid/grid.pem", "superlink/superlink.key",
            "evs/ev-1/grid-token", "evs/ev-1/node.key", "keys/ev-1.pub"} <= set(made)
    again = credentials(tmp_path)
    assert again.returncode == 0, again.stderr
    assert files(tmp_path) == made


def test_a_file_it_would_replace_is_refused_and_kept(tmp_path: Path) -> None:
    assert credentials(tmp_path).returncode == 0
    (tmp_path / "ca" / "ca.pem").unlink()  # half of the CA's pair: a new pair would replace its key
    before = files(tmp_path)
    done = credentials(tmp_path)
    assert done.returncode == 2 and f"{tmp_path / 'ca-key' / 'ca.key'} exists without" in done.stderr
    assert files(tmp_path) == before
    (tmp_path / "ca-key" / "ca.key").unlink()
    assert credentials(tmp_path).returncode == 0  # both halves gone: a new CA
    token = tmp_path / "evs" / "ev-0" / "grid-token"
    token.write_text("a token of another grid\n")
    for insecure in ((), ("--insecure",)):
        done = credentials(tmp_path, *insecure)
        assert done.returncode == 2 and f"{token} exists and is not ev-0's token" in done.stderr
        assert token.read_text() == "a token of another grid\n"
    token.unlink()
    public = tmp_path / "keys" / "ev-1.pub"
    public.write_text("ssh-ed25519 AAAA another key\n")
    done = credentials(tmp_path)
    assert done.returncode == 2 and f"{public} exists and is not the public key of" in done.stderr
    assert public.read_text() == "ssh-ed25519 AAAA another key\n"
