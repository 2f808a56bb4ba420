#!/usr/bin/env bash
# clang-tidy (.clang-tidy's checks) on the project's own sources, through build/'s
# compile_commands.json (scripts/build.sh makes it). Tests and fuzz targets are left out:
# gtest's macros trip the bug-pattern checks without a bug behind them. Fails on any finding
# (.clang-tidy makes every warning an error); the whole log is build/tidy.log.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -f build/compile_commands.json ] || { echo "tidy: no build/compile_commands.json (run scripts/build.sh)"; exit 1; }
mapfile -t files < <(git ls-files 'renderer/src/*.cpp' 'protocol/src/*.cpp' 'sim/src/*.cpp' 'server/src/*.cpp' 'dicom/src/*.cpp' \
  'cli/*.cpp' 'bench/src/*.cpp' 'client-demo/*.cpp')
echo "tidy: ${#files[@]} files"
if run-clang-tidy -quiet -p build -j "${FLUORO_TIDY_JOBS:-2}" "${files[@]}" > build/tidy.log 2>&1; then
  echo "tidy: clean"
else
  sed 's/\x1b\[[0-9;]*m//g' build/tidy.log | grep -E '(warning|error): ' | sort -u
  echo "tidy: findings above (build/tidy.log)"
  exit 1
fi
