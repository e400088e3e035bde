#!/usr/bin/env bash
# cairn-sim: independent MAVLink clients for hil_sim/tests/clients.rs (issue 3).
# Sourced by .ci/setup after it creates the venv at "$CAIRN_VENV". Idempotent and pinned.
set -euo pipefail

VENV="${CAIRN_VENV:-/work/main/target/venv}"

# pymavlink and its dependencies.
ci_pip "sim.sh: pymavlink client" pymavlink==2.4.50 lxml==6.2.1 fastcrc==0.5.0
# MAVSDK-Python 3.17.x: gRPC client plus the mavsdk_server binary inside the wheel.
ci_pip "sim.sh: MAVSDK client" mavsdk==3.17.4 grpcio==1.86.0 protobuf==7.37.0
# MAVProxy as a headless router (--daemon --non-interactive), installed knowingly with
# --no-deps: its wheel requires vtk, quantized-mesh-tile, opencv-python and matplotlib on
# Linux for its map and 3-D GUI modules, which the router never imports, and opencv-python
# would overwrite the cv2 module of opencv-python-headless (perception.sh). The modules the
# router does import are installed pinned here; `pip check` allows exactly these four lines.
# Its router dependencies first, so no later install in this venv reports MAVProxy's gaps.
ci_pip "sim.sh: MAVProxy's router dependencies" pyserial==3.5 defusedxml==0.7.1 \
  pynmeagps==1.1.8 numpy==2.4.6
ci_pip_nodeps "sim.sh: MAVProxy router" MAVProxy==1.8.75
CAIRN_PIP_CHECK_ALLOW="${CAIRN_PIP_CHECK_ALLOW:-}
mavproxy 1.8.75 requires vtk, which is not installed.
mavproxy 1.8.75 requires quantized-mesh-tile, which is not installed.
mavproxy 1.8.75 requires opencv-python, which is not installed.
mavproxy 1.8.75 requires matplotlib, which is not installed."
export CAIRN_PIP_CHECK_ALLOW
ci_planning && return 0

"$VENV/bin/python" -W ignore -c "import pymavlink, mavsdk, MAVProxy" >/dev/null
test -x "$VENV/lib/python3."*/site-packages/mavsdk/bin/mavsdk_server || {
  echo "sim.sh: mavsdk_server binary missing from the mavsdk wheel" >&2
  exit 1
}
