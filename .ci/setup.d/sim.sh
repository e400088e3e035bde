#!/usr/bin/env bash
# cairn-sim: independent MAVLink clients for hil_sim/tests/clients.rs (issue 3).
# Sourced by .ci/setup after it creates the venv at "$CAIRN_VENV". Idempotent and pinned.
set -euo pipefail

VENV="${CAIRN_VENV:-/work/main/target/venv}"
PIP="$VENV/bin/pip"

# pymavlink and its dependencies.
"$PIP" install --quiet pymavlink==2.4.50 lxml==6.2.1 fastcrc==0.5.0
# MAVSDK-Python 3.17.x: gRPC client plus the mavsdk_server binary inside the wheel.
"$PIP" install --quiet mavsdk==3.17.4 grpcio==1.86.0 protobuf==7.37.0
# MAVProxy as a headless router (--daemon --non-interactive). Its GUI/map extras
# (opencv, vtk, matplotlib) are never imported in that mode, so only the modules the
# router needs are installed.
"$PIP" install --quiet --no-deps MAVProxy==1.8.75
"$PIP" install --quiet pyserial==3.5 defusedxml==0.7.1 pynmeagps==1.1.8 numpy==2.4.6

"$VENV/bin/python" -W ignore -c "import pymavlink, mavsdk, MAVProxy" >/dev/null
test -x "$VENV/lib/python3."*/site-packages/mavsdk/bin/mavsdk_server || {
  echo "sim.sh: mavsdk_server binary missing from the mavsdk wheel" >&2
  exit 1
}
