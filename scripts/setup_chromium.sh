#!/usr/bin/env bash
# Headless Chromium for the `report.html` rendering test (tests/report.rs, which
# CASCADE_CHROMIUM_TEST=1 turns on): Debian's `chromium` package, installed as root with
# apt-get when `chromium` is not on PATH; idempotent (a no-op once installed). Prints the
# binary's path as its last line.
set -euo pipefail
if ! command -v chromium >/dev/null; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends chromium >/dev/null
fi
command -v chromium
