#!/usr/bin/env bash
# Build the image with Podman on a machine without registry access: the base image from Debian's
# packages (deploy/make-base-image.sh, made once), and pip reaching the same indexes, wheel folders
# and CA bundle the host's pip uses (mounted read-only into the build).
#   sudo bash deploy/podman-build.sh [IMAGE]          (default fedv2g:local)
# Online, `podman build -f deploy/Dockerfile -t fedv2g:local .` (or `docker compose build`) needs none of this.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
image=${1:-fedv2g:local}
base=${FEDV2G_BASE_IMAGE:-localhost/fedv2g-base:bookworm}
podman image exists "$base" || bash deploy/make-base-image.sh "$base"
pip=${PIP:-.venv/bin/pip}
command -v "$pip" >/dev/null || pip=pip3
setting() {  # the host pip's value of one setting: environment first, then pip's config files
    local env_name=$1 key=$2
    if [[ -n ${!env_name:-} ]]; then echo "${!env_name}"; return; fi
    "$pip" config list 2>/dev/null | awk -F= -v k="$key" '$1 ~ "\\."k"$" {v=$2} END {gsub(/\x27/, "", v); print v}'
}
find_links=$(setting PIP_FIND_LINKS find-links)
extra_index=$(setting PIP_EXTRA_INDEX_URL extra-index-url)
index=$(setting PIP_INDEX_URL index-url)
cert=$(setting PIP_CERT cert)
mounts=() args=(--build-arg "BASE=$base")
for folder in $find_links; do mounts+=(-v "$folder:$folder:ro"); done
for url in $extra_index $index; do
    [[ $url == file://* ]] && { dir=${url#file://}; dir=${dir%/simple*}; mounts+=(-v "$dir:$dir:ro"); }
done
if [[ -n $cert ]]; then mounts+=(-v "$cert:/hostca.crt:ro"); args+=(--build-arg PIP_CERT=/hostca.crt); fi
[[ -n $find_links ]] && args+=(--build-arg "PIP_FIND_LINKS=$find_links" --build-arg "TORCH_SOURCE=--find-links ${find_links%% *}")
[[ -n $extra_index ]] && args+=(--build-arg "PIP_EXTRA_INDEX_URL=$extra_index")
[[ -n $index ]] && args+=(--build-arg "PIP_INDEX_URL=$index")
t0=$SECONDS
podman build --network host "${mounts[@]}" "${args[@]}" -t "$image" -f deploy/Dockerfile .
echo "podman-build: $image in $((SECONDS - t0)) s, $(podman image inspect --format '{{.Size}}' "$image" | numfmt --to=iec)" >&2
