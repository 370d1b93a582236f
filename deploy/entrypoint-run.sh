#!/usr/bin/env bash
# Submit the run: `entrypoint-run.sh flwr run APP CONNECTION ARGS...`. Writes the flwr CLI's
# connection "fedv2g" to the SuperLink $FEDV2G_SUPERLINK (TLS checked against $FEDV2G_ROOT_CERT,
# plaintext when that is empty; deploy/flwr-connection.sh), waits until it accepts connections, then
# execs the command.
set -euo pipefail
bash "$(dirname "$0")/flwr-connection.sh"
echo "run: SuperLink $FEDV2G_SUPERLINK is up; submitting"
exec "$@"
