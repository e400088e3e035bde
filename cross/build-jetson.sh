#!/usr/bin/env bash
# Builds the onboard agent (and the simulator, for bench tests on the device) for the Jetson
# Orin NX: aarch64, JetPack 6 (Ubuntu 22.04, glibc 2.35).
#
#   cross/build-jetson.sh            # release build into target-cross/aarch64-unknown-linux-gnu/release
#   cross/build-jetson.sh --setup    # first install the Debian cross toolchain (root)
#   cross/build-jetson.sh --test     # also run the unit tests under qemu-aarch64
#
# Uses Debian's rustc-web (a recent Rust with an arm64 std) because rustup cannot download
# another target here; linker and qemu runner come from .cargo/config.toml.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
TARGET=aarch64-unknown-linux-gnu
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$ROOT/target-cross}"
# Features: OpenCV is left out (libopencv-dev:arm64 cannot sit beside the host's); on the
# Jetson the camera uses JetPack's OpenCV through a native build with `--features opencv`.
FEATURES="${CAIRN_ONBOARD_FEATURES:-}"
setup=0 test=0
for arg in "$@"; do
  case "$arg" in
    --setup) setup=1 ;;
    --test) test=1 ;;
    *) echo "unknown argument: $arg" >&2; exit 2 ;;
  esac
done

if [ "$setup" = 1 ]; then
  dpkg --add-architecture arm64
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user rustc-web cargo-web libstd-rust-web-dev:arm64
fi

cd "$ROOT"
cargo=(env RUSTC=/usr/bin/rustc /usr/bin/cargo)
feature_args=()
[ -n "$FEATURES" ] && feature_args=(--features "$FEATURES")
"${cargo[@]}" build --locked --release --target "$TARGET" -p cairn-onboard -p cairn-sim "${feature_args[@]}"

out="$CARGO_TARGET_DIR/$TARGET/release"
for bin in cairn-onboard cairn-sim; do
  "$ROOT/cross/check-glibc.sh" "$out/$bin" 2.35
  printf '%s: %s bytes\n' "$bin" "$(stat -c %s "$out/$bin")"
done

if [ "$test" = 1 ]; then
  "${cargo[@]}" test --locked --target "$TARGET" -p cairn-proto -p cairn-onboard "${feature_args[@]}"
fi
