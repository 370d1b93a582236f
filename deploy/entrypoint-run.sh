#!/usr/bin/env bash
# Submit the run and follow it: `entrypoint-run.sh flwr run APP CONNECTION ARGS... --stream`. Writes the
# flwr CLI's connection "fedv2g" to the SuperLink $FEDV2G_SUPERLINK (TLS checked against
# $FEDV2G_ROOT_CERT, plaintext when that is empty; deploy/flwr-connection.sh), waits until it accepts
# connections, runs the command, then exits 0 only if the SuperLink has the run finished:completed
# (`flwr run --stream` itself returns 0 when a run fails; a ServerApp that learns nothing fails it).
set -euo pipefail
bash "$(dirname "$0")/flwr-connection.sh"
echo "run: SuperLink $FEDV2G_SUPERLINK is up; submitting"
connection="$4"
log="$(mktemp)"
"$@" 2>&1 | tee "$log"
run_id="$(grep -oE 'Successfully started run [0-9]+' "$log" | grep -oE '[0-9]+$' | head -n1 || true)"
[[ -n $run_id ]] || { echo "run: no run id in flwr run's output" >&2; exit 1; }
status="$(flwr ls "$connection" --run-id "$run_id" --format json \
    | python -c 'import json, sys; r = json.load(sys.stdin)["runs"][0]; print(r["status"], r.get("status-details") or "")')"
echo "run: run $run_id ended $status"
[[ $status == finished:completed* ]]
