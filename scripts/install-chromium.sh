#!/usr/bin/env bash
# Headless Chromium for tests/test_report.py (renders the HTML report to a PNG). Idempotent; run as root.
# Called by `make system-deps` (every scripts/install-*.sh runs before the tests).
set -euo pipefail
if command -v chromium >/dev/null 2>&1; then
    exit 0
fi
export DEBIAN_FRONTEND=noninteractive
# wait for another apt/dpkg (up to 10 min) instead of failing on its lock
apt-get -o DPkg::Lock::Timeout=600 update
apt-get -o DPkg::Lock::Timeout=600 install -y --no-install-recommends chromium
command -v chromium >/dev/null
