#!/usr/bin/env bash
# Make a local Python base image from Debian's own packages, for machines that reach Debian's
# mirror but no container registry (so `python:3.11-slim-bookworm` cannot be pulled):
#   sudo bash deploy/make-base-image.sh [IMAGE]      (default localhost/fedv2g-base:bookworm)
# then build with it:
#   podman build --build-arg BASE=localhost/fedv2g-base:bookworm -t fedv2g:local -f deploy/Dockerfile .
# debootstrap's minbase Debian 12 with python3 (3.11, as the slim image), python3-venv and CA
# certificates; `python` names python3, as in the official image. About a minute; needs root,
# debootstrap and podman (apt-get install podman debootstrap).
set -euo pipefail
image=${1:-localhost/fedv2g-base:bookworm}
engine=${CONTAINER_ENGINE:-podman}
mirror=$(awk '$1 == "deb" && $3 ~ /^bookworm$/ {print $2; exit}' /etc/apt/sources.list /etc/apt/sources.list.d/*.list \
    2>/dev/null || true)
if [[ -z $mirror ]]; then  # deb822 sources (Debian 12's default layout)
    mirror=$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/*.sources 2>/dev/null || true)
fi
mirror=${mirror:-http://deb.debian.org/debian}
command -v debootstrap >/dev/null || { echo "make-base-image: needs debootstrap (apt-get install debootstrap)" >&2; exit 2; }
rootfs=$(mktemp -d)
trap 'rm -rf "$rootfs"' EXIT
echo "make-base-image: debootstrap bookworm from $mirror" >&2
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates bookworm "$rootfs" "$mirror" >/dev/null
ln -sf python3 "$rootfs/usr/bin/python"
rm -rf "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/cache/apt/archives/*.deb
tar -C "$rootfs" -c . | $engine import --change 'CMD ["python3"]' - "$image" >/dev/null
echo "make-base-image: $image ($($engine image inspect --format '{{.Size}}' "$image" | numfmt --to=iec))" >&2
