#!/usr/bin/env bash
# fluorod through a slow link: one session streaming to fluoro-loadtest, both inside a network
# namespace of their own whose loopback (MTU 1500) is limited by `tc ... tbf` (this kernel has
# tbf, not netem). Prints a table: delivered fps, pose-to-frame ms p50 / p99, bytes per frame,
# for each daemon given, in the same run. Needs root (unshare -n, tc).
#
#   bash bench/slow_link.sh [--daemon NAME=PATH ...] [--cases "5mbit:512:on 20mbit:1024:on ..."]
#                           [--fps 20] [--duration 8]
# A case is RATE:SIZE:NOISE[:SESSIONS[:FORMAT]]; RATE "none" is plain loopback (no tbf, lo's own
# MTU); FORMAT jpeg (the default) or h264.
# The defaults are issue 29's: 512² with noise through 5 Mbit/s, 1024² with noise through
# 20 Mbit/s, 512² without noise through 5 Mbit/s, a 20 fps session and a pose every 50 ms.
set -euo pipefail
cd "$(dirname "$0")/.."
daemons=()
cases="5mbit:512:on 20mbit:1024:on 5mbit:512:off"
fps=20
duration=8
while [ $# -gt 0 ]; do
  case "$1" in
    --daemon) daemons+=("$2"); shift 2 ;;
    --cases) cases="$2"; shift 2 ;;
    --fps) fps="$2"; shift 2 ;;
    --duration) duration="$2"; shift 2 ;;
    *) echo "slow_link: unknown option $1" >&2; exit 2 ;;
  esac
done
[ ${#daemons[@]} -gt 0 ] || daemons=("this=build/server/fluorod")
loadtest=build/client-demo/fluoro-loadtest
[ -x "$loadtest" ] || { echo "slow_link: build fluoro-loadtest first (scripts/build.sh)" >&2; exit 1; }
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT

# One case inside a fresh namespace: the link, the daemon, the client; the report as JSON.
run_case() {  # daemon rate size noise json fps duration loadtest sessions format
  unshare -n bash -s "$@" <<'INSIDE'
set -euo pipefail
daemon=$1 rate=$2 size=$3 noise=$4 json=$5 fps=$6 duration=$7 loadtest=$8 sessions=$9 format=${10}
ip link set lo up
if [ "$rate" != none ]; then
  ip link set lo mtu 1500   # lo's 64 KiB MTU is larger than any sane tbf burst
  tc qdisc add dev lo root tbf rate "$rate" burst 32kb latency 50ms
fi
port_file=$(mktemp)
rm -f "$port_file"
"$daemon" --port 0 --port-file "$port_file" --io-threads 2 --encode-threads 2 > "$json.log" 2>&1 &
pid=$!
for _ in $(seq 300); do [ -s "$port_file" ] && break; sleep 0.1; done
port=$(cat "$port_file")
"$loadtest" --url "http://127.0.0.1:$port" --sessions "$sessions" --fps "$fps" --control-hz "$fps" \
  --duration "$duration" --warmup 2 --size "${size}x${size}" --noise "$noise" --format "$format" --json "$json" \
  > /dev/null || true
kill "$pid"; wait "$pid" 2>/dev/null || true
INSIDE
}

echo "| daemon | link | sessions | size | noise | format | fps each (asked $fps) | pose-to-frame ms p50 / p99 | kB per frame |"
echo "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"
for c in $cases; do
  IFS=: read -r rate size noise sessions format <<< "$c"
  sessions=${sessions:-1}
  format=${format:-jpeg}
  for d in "${daemons[@]}"; do
    name=${d%%=*}
    path=${d#*=}
    json="$out/$name-$rate-$size-$noise-$sessions-$format.json"
    run_case "$(realpath "$path")" "$rate" "$size" "$noise" "$json" "$fps" "$duration" \
      "$(realpath "$loadtest")" "$sessions" "$format"
    python3 - "$json" "$name" "$rate" "$size" "$noise" "$sessions" "$format" <<'PY'
import json, sys
path, name, rate, size, noise, sessions, fmt = sys.argv[1:]
link = "loopback" if rate == "none" else rate
try:
    r = json.load(open(path))["summary"]
except (OSError, ValueError, KeyError):
    print(f"| {name} | {link} | {sessions} | {size}² | {noise} | {fmt} | no report | | |")
    sys.exit(0)
kb = r["bytes_per_s"] / max(r["fps_total"], 1e-9) / 1000
errors = f" ({r['errors']} errors)" if r.get("errors") else ""
print(f"| {name} | {link} | {sessions} | {size}² | {noise} | {fmt}{errors} | {r['fps_median']:.1f} | "
      f"{r['latency_ms_p50']:.0f} / {r['latency_ms_p99']:.0f} | {kb:.1f} |")
PY
  done
done
