#!/usr/bin/env bash
# Installs Debian's chromium for the report's browser test (crates/pipeline/tests/report_browser.rs)
# when it is missing. Called by .ci/run; safe to run again.
set -euo pipefail
if [ -x /usr/bin/chromium ]; then
    echo "chromium: $(/usr/bin/chromium --version 2>/dev/null || echo present)"
    exit 0
fi
export DEBIAN_FRONTEND=noninteractive
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
$SUDO apt-get update
$SUDO apt-get install -y chromium
/usr/bin/chromium --version
