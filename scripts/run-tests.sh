#!/usr/bin/env bash
# All tests: installs what they need (plastimatch, clang too), checks the format, builds, runs
# clang-tidy, runs the fuzz targets briefly, then ctest (the sanitized daemons' runs included).
# Rendering tests run for real on Mesa's llvmpipe through headless EGL. Real-CT tests read
# $FLUORO_DATA_DIR/ct (default ../shared/data/ct beside the checkout) and say so when absent.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh --test
bash scripts/check-format.sh   # clang-format, before anything is built
bash scripts/build.sh
bash scripts/tidy.sh           # clang-tidy's stated checks (.clang-tidy) on the sources
# The libFuzzer targets (clang), a few seconds each from their seed corpora (scripts/fuzz.sh
# runs them for as long as asked); then ctest, whose summary closes the run.
bash scripts/fuzz.sh "${FLUORO_FUZZ_SECONDS:-10}"
ctest --test-dir build --output-on-failure -j2 --timeout 900
