#!/usr/bin/env bash
# Operator console (gcs/ui): Debian's Chromium and ChromeDriver for the browser test
# (tests/tests/console_e2e.rs), the pinned npm packages (package-lock.json: vite 7, leaflet,
# playwright-core) and the built console in gcs/ui/dist. Sourced by .ci/setup; idempotent.
#
# One concern at a time, each only when its command is missing: the machine image ships
# Node 20 with its own npm (not Debian's packages), and Debian's nodejs/npm conflict with it.
set -euo pipefail

: "${CAIRN_ROOT:=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)}"

ci_apt_for_cmd chromium "ui.sh: browser for the console e2e test" chromium
ci_apt_for_cmd chromedriver "ui.sh: WebDriver for the console e2e test" chromium-driver
ci_apt_for_cmd node "ui.sh: Node.js to build the console" nodejs
ci_apt_for_cmd npm "ui.sh: npm to install the console's packages" npm
ci_planning && return 0

ui="$CAIRN_ROOT/gcs/ui"
if command -v npm >/dev/null 2>&1; then
    # vite 7 needs Node ^20.19 or >= 22.12 (Debian 12's own nodejs is 18).
    if ! node -e 'const [a,b]=process.versions.node.split(".").map(Number); process.exit((a===20&&b>=19)||(a===22&&b>=12)||a>22?0:1)'; then
        echo "ui.sh: node $(node --version) is too old for vite 7 (needs ^20.19 or >= 22.12)" >&2
        return 1 2>/dev/null || exit 1
    fi
    # npm ci only when the lock file changed since the last install.
    stamp="$ui/node_modules/.cairn-lock-sha"
    want="$(sha256sum "$ui/package-lock.json" | cut -d' ' -f1)"
    if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
        (cd "$ui" && npm ci --no-audit --no-fund --loglevel=error)
        echo "$want" > "$stamp"
    fi
    (cd "$ui" && npx --no-install vite build --logLevel warn)
else
    echo "ui.sh: npm missing; the console e2e test will fail under CAIRN_REQUIRE_EXTERNAL" >&2
fi
