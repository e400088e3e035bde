#!/usr/bin/env bash
# Operator console (gcs/ui): Debian's Chromium for the browser test (gcs/tests/console_e2e.rs),
# the pinned npm packages (package-lock.json: vite 7, leaflet, playwright-core) and the
# built console in gcs/ui/dist. Sourced by .ci/setup; idempotent.
set -euo pipefail

: "${CAIRN_ROOT:=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)}"

if ! command -v chromium >/dev/null 2>&1 || ! command -v node >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ]; then
        # Debian 12 (bookworm) packages; npm brings node.
        apt-get install -y --no-install-recommends chromium chromium-driver nodejs npm
    else
        echo "ui.sh: chromium/node missing and not root; the console e2e test will skip" >&2
    fi
fi

ui="$CAIRN_ROOT/gcs/ui"
if command -v npm >/dev/null 2>&1; then
    # npm ci only when the lock file changed since the last install.
    stamp="$ui/node_modules/.cairn-lock-sha"
    want="$(sha256sum "$ui/package-lock.json" | cut -d' ' -f1)"
    if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
        (cd "$ui" && npm ci --no-audit --no-fund --loglevel=error)
        echo "$want" > "$stamp"
    fi
    (cd "$ui" && npx --no-install vite build --logLevel warn)
fi
