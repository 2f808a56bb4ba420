#!/usr/bin/env bash
# Configures and builds Fluoro (Release, 2 jobs: these machines have 2 cores): every target, or
# only the ones named (scripts/run-demo.sh builds fluorod alone; scripts/run-tests.sh then builds
# the rest in the same build/, reusing what is built).
set -euo pipefail
cd "$(dirname "$0")/.."
cmake --preset release > build-configure.log 2>&1 || { cat build-configure.log; exit 1; }
if [ $# -eq 0 ]; then
  cmake --build --preset release
else
  cmake --build --preset release --target "$@"
fi
