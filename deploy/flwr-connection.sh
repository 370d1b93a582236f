#!/usr/bin/env bash
# Write $FLWR_HOME/config.toml: the `fedv2g` SuperLink connection of the flwr CLI at $FEDV2G_SUPERLINK
# (host:port), over TLS checked against $FEDV2G_ROOT_CERT, or plaintext when that is empty (an
# insecure stack), then wait until the SuperLink accepts connections (FEDV2G_WAIT_S, default 300 s).
set -euo pipefail
: "${FEDV2G_SUPERLINK:?}" "${FLWR_HOME:?}"
mkdir -p "$FLWR_HOME"
if [[ -n ${FEDV2G_ROOT_CERT:-} ]]; then
    security="root-certificates = \"$FEDV2G_ROOT_CERT\""
else
    security="insecure = true"
fi
cat > "$FLWR_HOME/config.toml" <<TOML
[superlink]
default = "fedv2g"

[superlink.fedv2g]
address = "$FEDV2G_SUPERLINK"
$security
TOML
host=${FEDV2G_SUPERLINK%:*} port=${FEDV2G_SUPERLINK##*:}
deadline=$((SECONDS + ${FEDV2G_WAIT_S:-300}))
until (exec 3<>"/dev/tcp/$host/$port") 2>/dev/null; do
    ((SECONDS < deadline)) || { echo "SuperLink $FEDV2G_SUPERLINK unreachable" >&2; exit 1; }
    sleep 1
done
