#!/usr/bin/env bash
# Build the rpic_can image with podman on a machine without a Docker daemon or registry access
# (DESIGN.md §8): a local Debian base image from debootstrap, then the project's Dockerfile.
#
#   tools/build_image.sh [TAG]          default TAG: localhost/rpic-can:latest
#
# The base image (localhost/python-base:bookworm) is cached in podman's store between runs.
# Needs root, podman, runc and debootstrap (Debian packages).
set -euo pipefail
cd "$(dirname "$0")/.."
tag="${1:-localhost/rpic-can:latest}"
base="localhost/python-base:bookworm"
ulimits=(--ulimit nofile=1024:1024 --ulimit nproc=1024:1024)

for tool in podman debootstrap; do
    if ! command -v "$tool" >/dev/null 2>&1; then
        echo "build_image.sh: '$tool' not found; install it with: sudo apt-get install -y podman runc debootstrap (or run .ci/install-system-deps as root)" >&2
        exit 2
    fi
done

if ! podman image exists "$base"; then
    root="$(mktemp -d /tmp/rpic-base.XXXXXX)"
    trap 'rm -rf "$root"' EXIT
    echo "building the base image $base with debootstrap (about 30 s)" >&2
    debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates bookworm "$root" >/dev/null
    tar -C "$root" -c . | podman import - "$base" >/dev/null
fi

podman build --isolation=chroot "${ulimits[@]}" \
    -v /etc/ssl/certs/ca-certificates.crt:/etc/ssl/certs/ca-certificates.crt:ro \
    --build-arg BASE="$base" -t "$tag" -f Dockerfile .
