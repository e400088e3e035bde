#!/usr/bin/env bash
# CI proof of the Jetson build (issue 9): cross-builds the onboard agent for aarch64, checks its
# glibc needs against JetPack 6 (2.35), runs the unit tests under qemu-aarch64, and flies a
# short SITL mission with the aarch64 agent under emulation against the x86-64 simulator.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
TARGET=aarch64-unknown-linux-gnu
export CARGO_TARGET_DIR="${CAIRN_CROSS_TARGET_DIR:-$ROOT/target-cross}"
QEMU="qemu-aarch64 -L /usr/aarch64-linux-gnu -E LD_LIBRARY_PATH=/usr/aarch64-linux-gnu/lib"

if ! dpkg -s gcc-aarch64-linux-gnu qemu-user rustc-web cargo-web libstd-rust-web-dev:arm64 >/dev/null 2>&1; then
  dpkg --add-architecture arm64
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user rustc-web cargo-web libstd-rust-web-dev:arm64
fi
cross_cargo=(env RUSTC=/usr/bin/rustc /usr/bin/cargo)

echo "--- aarch64 unit tests under qemu"
"${cross_cargo[@]}" test --locked --target "$TARGET" -p cairn-proto -p cairn-onboard --lib

echo "--- aarch64 agent binary"
"${cross_cargo[@]}" build --locked --target "$TARGET" -p cairn-onboard --bin cairn-onboard
bin="$CARGO_TARGET_DIR/$TARGET/debug/cairn-onboard"
file "$bin" 2>/dev/null || true
cross/check-glibc.sh "$bin" 2.35
echo "cairn-onboard (aarch64, debug) size: $(stat -c %s "$bin") bytes"
$QEMU "$bin" --version

echo "--- SITL flight: aarch64 agent under qemu vs x86-64 cairn-sim"
# The host test starts the sim and a broker, runs CAIRN_ONBOARD_CMD, and reports VmRSS.
CAIRN_ONBOARD_CMD="$QEMU $bin" cargo test --locked -p cairn-onboard --test resident_memory -- --nocapture
