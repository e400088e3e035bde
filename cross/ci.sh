#!/usr/bin/env bash
# CI proof of the Jetson build (issue 9): cross-builds the onboard agent for aarch64, checks its
# glibc needs against JetPack 6 (2.35), runs the unit tests under qemu-aarch64, and flies a
# short SITL mission with the aarch64 agent under emulation against the x86-64 simulator.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
TARGET=aarch64-unknown-linux-gnu
# The host side (simulator, broker, test harness) reuses the caller's target dir, which the
# host test run already filled.
HOST_TARGET_DIR="${CAIRN_HOST_TARGET_DIR:-${CARGO_TARGET_DIR:-$ROOT/target}}"
export CARGO_TARGET_DIR="${CAIRN_CROSS_TARGET_DIR:-$ROOT/target-cross}"
QEMU="qemu-aarch64 -L /usr/aarch64-linux-gnu -E LD_LIBRARY_PATH=/usr/aarch64-linux-gnu/lib"

CAIRN_ROOT="$ROOT" . cross/setup.sh
# Dependencies unoptimised and no debug info: this build exists to prove the target works,
# and on 2 cores the workspace's opt-level 2 for dependencies doubles a cold build.
cross_cargo=(env RUSTC=/usr/bin/rustc /usr/bin/cargo
  --config 'profile.dev.package."*".opt-level=0' --config 'profile.dev.debug=0')
# The features the Jetson build leaves out here (OpenCV cannot be installed for arm64 beside
# the host's); CAIRN_ONBOARD_FEATURES adds some back.
feature_args=(--no-default-features)
[ -n "${CAIRN_ONBOARD_FEATURES:-}" ] && feature_args+=(--features "$CAIRN_ONBOARD_FEATURES")

echo "--- aarch64 unit tests under qemu"
start=$(date +%s)
"${cross_cargo[@]}" test --locked --target "$TARGET" -p cairn-proto -p cairn-onboard --lib "${feature_args[@]}"

echo "--- aarch64 agent binary"
"${cross_cargo[@]}" build --locked --target "$TARGET" -p cairn-onboard --bin cairn-onboard "${feature_args[@]}"
echo "aarch64 build and tests took $(( $(date +%s) - start )) s"
bin="$CARGO_TARGET_DIR/$TARGET/debug/cairn-onboard"
file "$bin" 2>/dev/null || true
cross/check-glibc.sh "$bin" 2.35
echo "cairn-onboard (aarch64, debug) size: $(stat -c %s "$bin") bytes"
$QEMU "$bin" --version

echo "--- SITL flight: aarch64 agent under qemu vs x86-64 cairn-sim"
# The host test starts the sim and a broker, runs CAIRN_ONBOARD_CMD, and reports VmRSS.
CAIRN_ONBOARD_CMD="$QEMU $bin" CARGO_TARGET_DIR="$HOST_TARGET_DIR" \
  cargo test --locked -p cairn-onboard --test resident_memory -- --nocapture
