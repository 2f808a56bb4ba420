#!/usr/bin/env bash
# All tests: installs what they need (plastimatch too), builds, runs ctest. Rendering tests
# run for real on Mesa's llvmpipe through headless EGL. Real-CT tests read
# $FLUORO_DATA_DIR/ct (default ../shared/data/ct beside the checkout) and say so when absent.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh --test
bash scripts/build.sh
ctest --test-dir build --output-on-failure -j2 --timeout 900
