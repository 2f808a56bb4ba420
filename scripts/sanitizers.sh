#!/usr/bin/env bash
# The sanitizer builds (presets "asan" and "tsan"; RelWithDebInfo, gcc): AddressSanitizer +
# UndefinedBehaviorSanitizer run the protocol, volume-I/O and server tests; ThreadSanitizer
# runs the server's threading tests (pacing, load while streaming, disconnects, shutdown,
# racing deletes, hostile clients). fluorod runs sanitized inside them: a report in its log
# fails the test (tests/test_server.cpp, Daemon). Suppressions: tests/sanitizers/.
#   bash scripts/sanitizers.sh [asan|tsan|all]
set -euo pipefail
cd "$(dirname "$0")/.."
which=${1:-all}
here=$(pwd)
targets=(test_server test_protocol test_volume_io)
run() {
  local preset=$1 filter=$2
  cmake --preset "$preset" > "build-$preset-configure.log" 2>&1 || { cat "build-$preset-configure.log"; exit 1; }
  cmake --build --preset "$preset" --target "${targets[@]}"
  ctest --test-dir "build-$preset" --output-on-failure -j1 --timeout 600 -R "$filter"
}
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1:suppressions=$here/tests/sanitizers/ubsan.supp"
export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1"
export LSAN_OPTIONS="suppressions=$here/tests/sanitizers/lsan.supp:print_suppressions=0"
export TSAN_OPTIONS="halt_on_error=1:second_deadlock_stack=1:suppressions=$here/tests/sanitizers/tsan.supp"
if [ "$which" = asan ] || [ "$which" = all ]; then
  run asan '^(Protocol|VolumeIo|Server|Hostile|Realism)\.'
fi
if [ "$which" = tsan ] || [ "$which" = all ]; then
  run tsan '^(Server\.(FramesArriveAtTheRequestedRate|AClientThatStopsReading|AnAbruptDisconnect|SigtermTells|ALoadDoesNotStall|MjpegStream)|Hostile\.(RacingDeletes|HostileClients|InvalidUtf8))'
fi
