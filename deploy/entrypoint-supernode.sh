#!/usr/bin/env bash
# Start one EV's SuperNode: `entrypoint-supernode.sh flower-supernode ARGS...` execs the command with
# --node-config built from the environment and this EV's own grid token, read from its volume
# (written by deploy/credentials.py), so the token is never written in docker-compose.yml. With
# FEDV2G_GRID_ROOT_CERT (the stack's CA), the ClientApp reaches the grid over TLS checked against it.
set -euo pipefail
: "${FEDV2G_PARTITION_ID:?}" "${FEDV2G_NUM_PARTITIONS:?}" "${FEDV2G_GRID_ADDRESS:?}" "${FEDV2G_GRID_TOKEN_FILE:?}"
for _ in $(seq 60); do
    [[ -s $FEDV2G_GRID_TOKEN_FILE ]] && break
    sleep 1
done
[[ -s $FEDV2G_GRID_TOKEN_FILE ]] || { echo "supernode: no grid token in $FEDV2G_GRID_TOKEN_FILE" >&2; exit 1; }
token=$(<"$FEDV2G_GRID_TOKEN_FILE")
[[ $token =~ ^[0-9a-f]{64}$ ]] || { echo "supernode: $FEDV2G_GRID_TOKEN_FILE holds no token" >&2; exit 1; }
tls=""
[[ -n ${FEDV2G_GRID_ROOT_CERT:-} ]] && tls=" grid-root-cert=\"$FEDV2G_GRID_ROOT_CERT\""
exec "$@" --node-config "partition-id=$FEDV2G_PARTITION_ID num-partitions=$FEDV2G_NUM_PARTITIONS \
grid-address=\"$FEDV2G_GRID_ADDRESS\" grid-token=\"$token\"$tls"
