#!/usr/bin/env bash
# What the aarch64 proof (cross/ci.sh) needs from Debian: the cross linker and libc, qemu-user,
# and Debian's rustc-web with the arm64 standard library (rustup cannot fetch targets here).
# Sourced by cross/ci.sh and, in plan mode, by .ci/check-deps.
set -euo pipefail
: "${CAIRN_ROOT:=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)}"
# shellcheck source=../.ci/lib.sh
. "$CAIRN_ROOT/.ci/lib.sh"
ci_apt_need "cross/setup.sh: aarch64 build and qemu" \
  gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user rustc-web cargo-web \
  libstd-rust-web-dev:arm64
