#!/usr/bin/env bash
# Submit the run: `entrypoint-run.sh flwr run APP CONNECTION ARGS...`. Writes $FLWR_HOME/config.toml
# naming the SuperLink $FEDV2G_SUPERLINK (host:port, insecure) as the connection "fedv2g", waits
# until it accepts connections (up to FEDV2G_WAIT_S seconds, default 300), then execs the command.
set -euo pipefail
: "${FEDV2G_SUPERLINK:?}" "${FLWR_HOME:?}"
mkdir -p "$FLWR_HOME"
cat > "$FLWR_HOME/config.toml" <<TOML
[superlink]
default = "fedv2g"

[superlink.fedv2g]
address = "$FEDV2G_SUPERLINK"
insecure = true
TOML
host=${FEDV2G_SUPERLINK%:*} port=${FEDV2G_SUPERLINK##*:}
deadline=$((SECONDS + ${FEDV2G_WAIT_S:-300}))
until (exec 3<>"/dev/tcp/$host/$port") 2>/dev/null; do
    ((SECONDS < deadline)) || { echo "run: SuperLink $FEDV2G_SUPERLINK unreachable" >&2; exit 1; }
    sleep 1
done
echo "run: SuperLink $FEDV2G_SUPERLINK is up; submitting"
exec "$@"
