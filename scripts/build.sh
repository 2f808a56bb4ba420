#!/usr/bin/env bash
# Configures and builds Fluoro (Release, 2 jobs: these machines have 2 cores).
set -euo pipefail
cd "$(dirname "$0")/.."
cmake --preset release > build-configure.log 2>&1 || { cat build-configure.log; exit 1; }
cmake --build --preset release
