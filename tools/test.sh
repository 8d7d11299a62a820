#!/usr/bin/env bash
# Install what the tests need and run them (the README's test command; .ci/run runs it).
#  - Qt's libraries, Xvfb and Mesa for the viewer's GPU test, Debian's chromium and
#    firefox-esr for the web-bundle tests, when apt-get is there and
#    they are missing (without them those tests are skipped, everything else still runs);
#  - the project with its test extra (pytest, pytest-qt, hypothesis, onnx, mypy, playwright —
#    used only to drive the system chromium; it downloads no browser —, build and twine for
#    the packaging test, which builds the wheel and installs it into a fresh environment);
#  - the Khronos glTF validator (npm: gltf-validator) in ~/.cache/unroll-test, when npm is
#    there and it is missing (without it the GLB validation test is skipped);
#  - mypy on the core's rooms, the import contracts, then the tests.
set -euo pipefail
cd "$(dirname "$0")/.."
# What Qt's offscreen platform needs on a minimal Debian/Ubuntu (README, "Two commands").
QT_LIBS="libglib2.0-0 libxkbcommon0 libegl1 libfontconfig1 libdbus-1-3 libgl1"
# The viewer's GPU test (tests/qt/test_gpu_view.py): an X server with Mesa's OpenGL and what
# Qt's xcb platform links (without them that test is skipped).
QT_LIBS="$QT_LIBS xvfb libgl1-mesa-dri libxcb-cursor0 libxcb-icccm4 libxcb-keysyms1 \
libxcb-image0 libxcb-render-util0 libxcb-shape0 libxcb-randr0 libxcb-xkb1 libxkbcommon-x11-0"
missing_libs() { for p in $QT_LIBS; do dpkg -s "$p" >/dev/null 2>&1 \
    || dpkg -s "${p}t64" >/dev/null 2>&1 || echo "$p"; done; }
if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    want="$(missing_libs)"
    command -v chromium >/dev/null 2>&1 || want="$want chromium"
    # Playwright's bundled node driver links libatomic, which the browsers do not pull in.
    dpkg -s libatomic1 >/dev/null 2>&1 || want="$want libatomic1"
    command -v firefox-esr >/dev/null 2>&1 || want="$want firefox-esr"
    if [ -n "${want// /}" ]; then
        # shellcheck disable=SC2086
        (export DEBIAN_FRONTEND=noninteractive; apt-get update -qq \
            && apt-get install -y -qq $want >/dev/null) \
            || echo "tools/test.sh: could not install $want; browser tests may be skipped" >&2
    fi
elif [ "$(id -u)" != 0 ]; then
    echo "tools/test.sh: not root, so no system packages installed (Qt's libraries and the" \
         "browsers: README, Two commands); tests that need a missing one are skipped" >&2
fi
VALIDATOR_DIR="${UNROLL_GLTF_VALIDATOR:-$HOME/.cache/unroll-test/node_modules}"
if command -v npm >/dev/null 2>&1 && [ ! -d "$VALIDATOR_DIR/gltf-validator" ]; then
    npm install --silent --no-audit --no-fund --prefix "$(dirname "$VALIDATOR_DIR")" \
        gltf-validator@2.0.0-dev.3.10 >/dev/null 2>&1 \
        || echo "tools/test.sh: could not install gltf-validator; its test will be skipped" >&2
elif ! command -v npm >/dev/null 2>&1; then
    echo "tools/test.sh: npm not found, so the glTF validator test is skipped" >&2
fi
PYTHON="$(command -v python || command -v python3)"  # Debian has only python3 outside a venv
if ! "$PYTHON" -m pip --version >/dev/null 2>&1; then
    echo "tools/test.sh: $PYTHON has no pip; make and activate a virtual environment first" \
         "(README, Two commands: python3 -m venv .venv && . .venv/bin/activate)" >&2
    exit 1
fi
"$PYTHON" -m pip install -q -e '.[test]'
"$PYTHON" -m mypy  # the core's types (its rooms, listed in pyproject.toml)
# The rooms' contracts (pyproject.toml: no Qt in the core, layers, independence), as the
# `lint-imports` script does: through this Python, found whatever its PATH holds.
"$PYTHON" -c "import sys; from importlinter.cli import lint_imports_command as lint; sys.exit(lint())"
QT_QPA_PLATFORM=offscreen "$PYTHON" -m pytest -q "$@"
