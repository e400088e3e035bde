#!/usr/bin/env bash
# Installs a cross-built CAIRN release on an mCube over ssh, or rolls back.
#
#   cross/install.sh cairn@uav-3.local                # install the build from cross/build-jetson.sh
#   cross/install.sh cairn@uav-3.local --config my.toml   # also replace /etc/cairn/onboard.toml
#   cross/install.sh cairn@uav-3.local --rollback     # switch back to the previous release
#
# Layout on the device: /opt/cairn/releases/<version>/ holds each release, /opt/cairn/current
# points at the running one. The new config is validated ON THE DEVICE with the new binary
# (`cairn-onboard check-config`) before the switch; the service restarts only after that.
# The remote user needs sudo for systemctl and /etc.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
host="${1:?usage: install.sh USER@HOST [--config FILE] [--rollback]}"
shift
config="" rollback=0
while [ $# -gt 0 ]; do
  case "$1" in
    --config) config="$2"; shift 2 ;;
    --rollback) rollback=1; shift ;;
    *) echo "unknown argument: $1" >&2; exit 2 ;;
  esac
done
ssh_run() { ssh -o BatchMode=yes "$host" "$@"; }

if [ "$rollback" = 1 ]; then
  ssh_run 'set -e
    cur=$(readlink -f /opt/cairn/current)
    prev=$(ls -1dt /opt/cairn/releases/* | grep -vx "$cur" | head -n 1)
    [ -n "$prev" ] || { echo "no previous release to roll back to" >&2; exit 1; }
    sudo /opt/cairn/releases/$(basename "$prev")/cairn-onboard --config /etc/cairn/onboard.toml check-config
    sudo ln -sfn "$prev" /opt/cairn/current
    sudo systemctl restart cairn-onboard
    echo "rolled back to $(basename "$prev")"'
  exit 0
fi

out="${CARGO_TARGET_DIR:-$ROOT/target-cross}/aarch64-unknown-linux-gnu/release"
version="$(git -C "$ROOT" describe --always --dirty)-$(date -u +%Y%m%dT%H%M%SZ)"
stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
cp "$out/cairn-onboard" "$out/cairn-sim" "$ROOT/cross/deploy/prune-flight-logs.sh" "$ROOT/cross/README.md" "$stage/"
cp "$ROOT/cross/deploy/"*.service "$ROOT/cross/deploy/"*.timer "$ROOT/cross/deploy/cairn-tmpfiles.conf" "$stage/"
cp "${config:-$ROOT/cross/deploy/onboard.toml}" "$stage/onboard.toml"

ssh_run "mkdir -p /tmp/cairn-$version"
scp -q -o BatchMode=yes "$stage"/* "$host:/tmp/cairn-$version/"
ssh_run "set -e
  s=/tmp/cairn-$version r=/opt/cairn/releases/$version
  id cairn >/dev/null 2>&1 || sudo useradd --system --home /var/lib/cairn --shell /usr/sbin/nologin --groups dialout,video cairn
  sudo mkdir -p \$r /etc/cairn
  sudo install -m 0755 \$s/cairn-onboard \$s/cairn-sim \$s/prune-flight-logs.sh \$r/
  sudo install -m 0644 \$s/README.md \$r/
  if [ ! -f /etc/cairn/onboard.toml ] || [ -n '$config' ]; then sudo install -m 0640 -g cairn \$s/onboard.toml /etc/cairn/onboard.toml; fi
  sudo \$r/cairn-onboard --config /etc/cairn/onboard.toml check-config
  sudo install -m 0644 \$s/*.service \$s/*.timer /etc/systemd/system/
  sudo install -m 0644 \$s/cairn-tmpfiles.conf /etc/tmpfiles.d/cairn.conf
  sudo systemd-tmpfiles --create /etc/tmpfiles.d/cairn.conf
  sudo ln -sfn \$r /opt/cairn/current
  sudo systemctl daemon-reload
  sudo systemctl enable --now cairn-prune-logs.timer
  sudo systemctl enable cairn-onboard
  sudo systemctl restart cairn-onboard
  rm -rf \$s
  echo installed $version"
