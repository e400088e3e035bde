#!/usr/bin/env bash
# Helpers shared by .ci/setup.d/*.sh and cross/setup.sh. Every apt package and pip pin a setup
# script can install goes through them, one concern per call, so that
#   - a machine that already has some of the packages (or ships a tool another way, like the
#     image's Node 20 with its bundled npm) is asked to install only what it lacks, and
#   - .ci/check-deps can collect what every script would install on this machine and ask apt
#     and pip to resolve it all together, without installing anything.
#
# CAIRN_SETUP_PLAN=DIR: plan mode. The helpers append to DIR/apt.txt, DIR/pip.txt and
# DIR/pip-nodeps.txt ("<package or pin>\t<why>") and install nothing; scripts return right
# after their declarations (`ci_planning && return 0`).

ci_planning() { [ -n "${CAIRN_SETUP_PLAN:-}" ]; }

: "${CAIRN_ROOT:=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)}"

# Runs `apt-get update` once per checkout (and again when a foreign architecture was added).
ci_apt_update_once() {
  local stamp="$CAIRN_ROOT/target/.apt-updated"
  [ "$(id -u)" = 0 ] || return 0
  if [ ! -f "$stamp" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$(dpkg --print-foreign-architectures | tr '\n' ' ')" ]; then
    apt-get update -qq
    mkdir -p "$CAIRN_ROOT/target"
    dpkg --print-foreign-architectures | tr '\n' ' ' >"$stamp"
  fi
}

# Enables the architecture of every `pkg:arch` argument that dpkg does not know yet.
ci_apt_arches() {
  local p arch added=0
  for p in "$@"; do
    case "$p" in *:*) arch="${p##*:}" ;; *) continue ;; esac
    [ "$arch" = "$(dpkg --print-architecture)" ] && continue
    if ! dpkg --print-foreign-architectures | grep -qx "$arch"; then
      [ "$(id -u)" = 0 ] || { echo "apt: need root to add architecture $arch" >&2; return 1; }
      dpkg --add-architecture "$arch"
      added=1
    fi
  done
  [ "$added" = 0 ] || ci_apt_update_once
}

# ci_apt_install WHY PKG...: installs PKGs (all of them: callers pass only missing ones).
ci_apt_install() {
  local why="$1"
  shift
  [ $# -gt 0 ] || return 0
  if ci_planning; then
    local p
    for p in "$@"; do printf '%s\t%s\n' "$p" "$why" >>"$CAIRN_SETUP_PLAN/apt.txt"; done
    return 0
  fi
  if [ "$(id -u)" != 0 ]; then
    echo "$why: not root, cannot apt-get install $*; tests that need them will fail or skip" >&2
    return 0
  fi
  echo "apt: $why: $*"
  ci_apt_arches "$@"
  ci_apt_update_once
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@"
}

# Whether dpkg has PKG installed (`dpkg -s` also succeeds for a removed package whose
# configuration files remain).
ci_dpkg_installed() {
  [ "$(dpkg-query -W -f='${Status}' "$1" 2>/dev/null)" = "install ok installed" ]
}

# ci_apt_need WHY PKG...: installs the PKGs dpkg does not have.
ci_apt_need() {
  local why="$1" p missing=()
  shift
  for p in "$@"; do ci_dpkg_installed "$p" || missing+=("$p"); done
  ci_apt_install "$why" "${missing[@]}"
}

# ci_apt_for_cmd CMD WHY PKG...: installs PKGs only when CMD is not on PATH (the machine may
# ship CMD outside Debian's packages; installing Debian's over it can conflict).
ci_apt_for_cmd() {
  local cmd="$1" why="$2"
  shift 2
  command -v "$cmd" >/dev/null 2>&1 && return 0
  ci_apt_need "$why" "$@"
}

# ci_pip WHY PIN...: pip-installs exact pins (name==version) into $CAIRN_VENV.
ci_pip() { ci_pip_as pip.txt "$@"; }

# ci_pip_nodeps WHY PIN...: the same with --no-deps, for a package whose declared
# requirements the project knowingly leaves out (say why at the call, and list the
# requirement lines `pip check` may then print in CAIRN_PIP_CHECK_ALLOW).
ci_pip_nodeps() { ci_pip_as pip-nodeps.txt "$@"; }

# ci_pip_as PLAN-FILE WHY PIN...: records into PLAN-FILE in plan mode, else installs
# (pip-nodeps.txt: with --no-deps).
ci_pip_as() {
  local file="$1" why="$2" p
  shift 2
  if ci_planning; then
    for p in "$@"; do printf '%s\t%s\n' "$p" "$why" >>"$CAIRN_SETUP_PLAN/$file"; done
    return 0
  fi
  local extra=()
  [ "$file" = pip-nodeps.txt ] && extra=(--no-deps)
  "$CAIRN_VENV/bin/pip" install --quiet --disable-pip-version-check "${extra[@]}" "$@"
}

# `pip check` over the venv: fails on any broken requirement except the lines allowed in
# CAIRN_PIP_CHECK_ALLOW (newline-separated, exact text of pip's line).
ci_pip_check() {
  local out line bad=0
  out="$("$CAIRN_VENV/bin/pip" check --disable-pip-version-check 2>&1)" && return 0
  while IFS= read -r line; do
    [ -n "$line" ] || continue
    [ "$line" = "No broken requirements found." ] && continue
    if printf '%s\n' "${CAIRN_PIP_CHECK_ALLOW:-}" | grep -qxF -- "$line"; then
      continue
    fi
    echo "pip check: $line" >&2
    bad=1
  done <<<"$out"
  if [ "$bad" = 1 ]; then
    echo "pip check: the venv $CAIRN_VENV has broken requirements (above)" >&2
    return 1
  fi
}
