#!/usr/bin/env bash
# SIGTERM while sessions stream: fluorod exits within 2 s (issue 29; it takes about 0.35 s
# here: 0.3 s of grace for the close frames, then the render thread's current job), with the
# frames still queued for the encoders dropped. Before, 4 sessions of 1024² with noise took
# 5.5-7.9 s: their backlog of encodes ran first.
#   tests/shutdown.sh FLUOROD LOADTEST
set -euo pipefail
fluorod=$1
loadtest=$2
run=$(mktemp -d)
trap 'kill "$pid" "$client" 2> /dev/null || true; rm -rf "$run"' EXIT
"$fluorod" --port 0 --port-file "$run/port" --io-threads 2 --encode-threads 2 2> "$run/log" &
pid=$!
client=
for _ in $(seq 300); do [ -s "$run/port" ] && break; sleep 0.1; done
[ -s "$run/port" ] || { cat "$run/log"; echo "shutdown: fluorod did not come up"; exit 1; }
"$loadtest" --url "http://127.0.0.1:$(cat "$run/port")" --sessions 4 --fps 30 --duration 60 \
  --warmup 1 --size 1024x1024 --noise on > "$run/client.log" 2>&1 &
client=$!
sleep 6
t0=$(date +%s%N)
kill -TERM "$pid"
status=0
wait "$pid" || status=$?
t1=$(date +%s%N)
ms=$(( (t1 - t0) / 1000000 ))
echo "shutdown: fluorod exited $status, ${ms} ms after SIGTERM with 4 sessions of 1024² streaming"
grep -E "shutdown:" "$run/log" | sed 's/^.*shutdown: /  /'
[ "$status" -eq 0 ] || { tail -20 "$run/log"; echo "shutdown: exit status $status"; exit 1; }
grep -q "info log: stopped" "$run/log" || { tail -20 "$run/log"; echo "shutdown: no 'stopped' in the log"; exit 1; }
[ "$ms" -le 2000 ] || { echo "shutdown: took over 2 s"; exit 1; }
