#!/usr/bin/env bash
# The soak: fluorod with the built-in phantom, tests/soak.cpp (fluoro-soak) driving 8 sessions
# with random poses, injections, format changes, reconnects and deletes, and a worker that
# uploads, uses and deletes a small volume; RSS and descriptor slopes at the end. The ended
# sessions' records go to a --state-dir (SQLite), as a node in service keeps them. 30 minutes by
# default; CI runs 2 (ctest soak.short). Needs a build (scripts/build.sh).
#   bash scripts/soak.sh [--seconds 1800] [--sessions 8] [--samples FILE.csv]
set -euo pipefail
cd "$(dirname "$0")/.."
build=${FLUORO_BUILD_DIR:-build}
seconds=1800
sessions=8
samples=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seconds) seconds=$2; shift 2 ;;
    --sessions) sessions=$2; shift 2 ;;
    --samples) samples=(--samples "$2"); shift 2 ;;
    *) echo "usage: soak.sh [--seconds S] [--sessions N] [--samples FILE.csv]"; exit 2 ;;
  esac
done
run=$(mktemp -d)
trap 'kill "$pid" 2> /dev/null || true; wait "$pid" 2> /dev/null || true; rm -rf "$run"' EXIT
"$build/cli/fluoro" phantom --dims 48x48x40 --out "$run/soak.nii" > /dev/null
"$build/server/fluorod" --port 0 --port-file "$run/port" --max-upload-mb 8 --session-idle-s 5 \
  --state-dir "$run/state" 2> "$run/fluorod.log" &
pid=$!
for _ in $(seq 300); do [ -s "$run/port" ] && break; sleep 0.1; done
[ -s "$run/port" ] || { cat "$run/fluorod.log"; echo "soak: fluorod did not start"; exit 1; }
echo "soak: fluorod pid $pid on port $(cat "$run/port"), $sessions sessions for $seconds s on $(nproc) cores"
status=0
"$build/tests/fluoro-soak" --url "http://127.0.0.1:$(cat "$run/port")" --pid "$pid" --seconds "$seconds" \
  --sessions "$sessions" --volume "$run/soak.nii" "${samples[@]}" || status=$?
echo "soak: the state folder at the end: $(du -sk "$run/state" | cut -f1) KiB ($(find "$run/state" -name '*.sqlite3*' -exec du -k {} + | awk '{s+=$1} END {print s}') KiB of SQLite)"
kill -0 "$pid" 2> /dev/null || { echo "soak: fluorod died"; tail -50 "$run/fluorod.log"; exit 1; }
grep -E "terminate|AddressSanitizer|runtime error" "$run/fluorod.log" && { echo "soak: fluorod reported an error"; exit 1; }
exit $status
