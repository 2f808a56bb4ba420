#!/usr/bin/env bash
# libFuzzer targets (tests/fuzz): builds them with Debian clang (preset "fuzz"), then runs each
# for SECONDS (default 20; CI passes a few, run it for hours by hand) from its seed corpus.
# New inputs go to build-fuzz/corpus/<target>, crashes to build-fuzz/crashes/<target>-*: a
# crash fails the script, and becomes a regression test.
#   bash scripts/fuzz.sh [SECONDS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-20}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(fuzz_control fuzz_session_spec fuzz_frame_header fuzz_device_points fuzz_router fuzz_volume)
command -v clang++ > /dev/null || { echo "fuzz: clang++ is not installed (scripts/install-deps.sh --test)"; exit 1; }
cmake --preset fuzz > build-fuzz-configure.log 2>&1 || { cat build-fuzz-configure.log; exit 1; }
cmake --build --preset fuzz --target "${targets[@]}"
mkdir -p build-fuzz/crashes
status=0
for t in "${targets[@]}"; do
  work=build-fuzz/corpus/$t
  mkdir -p "$work"
  cp -n tests/fuzz/corpus/$t/* "$work"/ 2> /dev/null || true
  # -timeout: an input taking this long is a hang; -rss_limit_mb: one that allocates past it
  # (a header's promise believed) is a finding too.
  if ! ASAN_OPTIONS=detect_leaks=0:allocator_may_return_null=1 \
       "build-fuzz/tests/fuzz/$t" "$work" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 \
       -artifact_prefix="build-fuzz/crashes/$t-" -print_final_stats=1 > "build-fuzz/$t.log" 2>&1; then
    echo "fuzz: $t FAILED (build-fuzz/$t.log):"
    tail -40 "build-fuzz/$t.log"
    status=1
  else
    echo "fuzz: $t $(grep -m1 -o 'stat::number_of_executed_units: *[0-9]*' "build-fuzz/$t.log" | grep -o '[0-9]*$') runs in ${seconds} s, corpus $(ls "$work" | wc -l) inputs, no crash"
  fi
done
exit $status
