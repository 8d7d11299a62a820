#!/usr/bin/env bash
# Install what the tests need and run them (the README's test command; .ci/run runs it).
#  - Debian's chromium and firefox-esr for the web-bundle tests, when apt-get is there and
#    they are missing (without them those tests are skipped, everything else still runs);
#  - the project with its test extra (pytest, pytest-qt, hypothesis, onnx, playwright —
#    used only to drive the system chromium; it downloads no browser).
set -euo pipefail
cd "$(dirname "$0")/.."
if { ! command -v chromium || ! command -v firefox-esr; } >/dev/null 2>&1 \
        && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    (export DEBIAN_FRONTEND=noninteractive; apt-get update -qq \
        && apt-get install -y -qq chromium firefox-esr >/dev/null) \
        || echo "tools/test.sh: could not install the browsers; their tests will be skipped" >&2
fi
python -m pip install -q -e '.[test]'
QT_QPA_PLATFORM=offscreen python -m pytest -q "$@"
