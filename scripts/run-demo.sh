#!/usr/bin/env bash
# The main job: installs what it needs, builds fluorod (and only it: the page is static files it
# serves), and runs it with the built-in phantom on http://127.0.0.1:8080 (FLUORO_BIND /
# FLUORO_PORT override), web page included: open it in a browser for a live view with C-arm
# sliders. Ctrl-C stops it cleanly. scripts/run-tests.sh builds the rest in the same build/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
bash scripts/build.sh fluorod
exec ./build/server/fluorod --bind "${FLUORO_BIND:-127.0.0.1}" --port "${FLUORO_PORT:-8080}" \
  --web-root client-demo/web "$@"
