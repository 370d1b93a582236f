#!/usr/bin/env bash
# One-shot `register` step of docker-compose.yml: registers every SuperNode's public key with the
# SuperLink (Flower's SuperNode authentication: the SuperLink, started with --enable-supernode-auth,
# admits only registered keys).
#   entrypoint-register.sh KEYS_DIR N
# KEYS_DIR holds ev-0.pub .. ev-{N-1}.pub (deploy/credentials.py). A key registered before (a SuperLink
# that kept its state) counts as registered. Needs FEDV2G_SUPERLINK (host:port) and FEDV2G_ROOT_CERT.
set -euo pipefail
[[ $# -eq 2 ]] || { echo "usage: $0 KEYS_DIR N" >&2; exit 2; }
keys=$1 n=$2
: "${FEDV2G_SUPERLINK:?}" "${FEDV2G_ROOT_CERT:?}" "${FLWR_HOME:?}"
bash "$(dirname "$0")/flwr-connection.sh"
for ((k = 0; k < n; k++)); do
    key="$keys/ev-$k.pub"
    [[ -s $key ]] || { echo "register: no public key $key" >&2; exit 1; }
    out=$(flwr supernode register "$key" fedv2g --name "ev-$k" --format json 2>&1) || true
    python3 - "$k" "$out" <<'PY' || exit 1
import json, sys
k, out = sys.argv[1], sys.argv[2]
try:
    reply = json.loads(out[out.index("{"):])
except ValueError:
    sys.exit(f"register: ev-{k}: {out[-500:]}")
if not reply.get("success") and "already in use" not in reply.get("error-message", ""):
    sys.exit(f"register: ev-{k}: {reply.get('error-message', out)[-500:]}")
PY
done
echo "register: $n SuperNode keys registered with $FEDV2G_SUPERLINK"
