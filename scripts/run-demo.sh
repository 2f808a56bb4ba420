#!/usr/bin/env bash
# The main job: installs what it needs, builds, and runs fluorod with the built-in phantom on
# http://127.0.0.1:8080 (FLUORO_BIND / FLUORO_PORT override), web page included: open it in a
# browser for a live view with C-arm sliders. Ctrl-C stops it cleanly.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
bash scripts/build.sh
exec ./build/server/fluorod --bind "${FLUORO_BIND:-127.0.0.1}" --port "${FLUORO_PORT:-8080}" \
  --web-root client-demo/web "$@"
