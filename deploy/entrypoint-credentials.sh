#!/usr/bin/env bash
# One-shot credentials step of docker-compose.yml (idempotent).
#   entrypoint-credentials.sh SECRET_FILE EVS_DIR N
# Makes the grid's secret once (SECRET_FILE, in the grid's volume) and writes EV k's own token,
# HMAC-SHA256(secret, "ev-k") (grid.world.ev_token), to EVS_DIR/ev-k/grid-token: each ev-k is a
# different volume, mounted only in supernode-k. Re-running keeps the secret, so tokens stay valid.
set -euo pipefail
[[ $# -eq 3 ]] || { echo "usage: $0 SECRET_FILE EVS_DIR N" >&2; exit 2; }
secret_file=$1 evs_dir=$2 n=$3
umask 077
if [[ ! -s $secret_file ]]; then
    python -c 'import secrets; print(secrets.token_hex(32))' > "$secret_file.tmp"
    mv "$secret_file.tmp" "$secret_file"
    echo "credentials: new grid secret in $secret_file"
fi
python - "$secret_file" "$evs_dir" "$n" <<'PY'
import sys
from pathlib import Path

from grid.service import read_secret
from grid.world import ev_token

secret, evs_dir, n = read_secret(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
for k in range(n):
    folder = evs_dir / f"ev-{k}"
    if not folder.is_dir():
        sys.exit(f"credentials: {folder} is missing: mount EV {k}'s volume there")
    tmp = folder / "grid-token.tmp"
    tmp.write_text(ev_token(secret, f"ev-{k}") + "\n")
    tmp.replace(folder / "grid-token")
print(f"credentials: wrote the grid tokens of {n} EVs under {evs_dir}")
PY
