#!/usr/bin/env bash
# The README's main job: scripts/run-demo.sh (install, build,
# exec fluorod) comes up, passes scripts/healthcheck.sh (the images' HEALTHCHECK), serves the
# page, and exits 0 on SIGTERM.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
run=$(mktemp -d)
trap 'rm -rf "$run"' EXIT
FLUORO_PORT=0 bash "$root/scripts/run-demo.sh" --port-file "$run/port" 2> "$run/log" &
pid=$!
for _ in $(seq 600); do [ -s "$run/port" ] && break; sleep 0.2; done
[ -s "$run/port" ] || { cat "$run/log"; echo "main job: fluorod did not come up"; kill "$pid"; exit 1; }
port=$(cat "$run/port")
bash "$root/scripts/healthcheck.sh" "$port" || { echo "main job: healthcheck failed"; kill "$pid"; exit 1; }
exec 3<>"/dev/tcp/127.0.0.1/$port"
printf 'GET / HTTP/1.0\r\n\r\n' >&3
grep -q 'app.js' <&3 || { echo "main job: / is not the trainer page"; kill "$pid"; exit 1; }
kill -TERM "$pid"
wait "$pid"
echo "main job: up on port $port, healthy, page served, clean exit on SIGTERM"
! bash "$root/scripts/healthcheck.sh" "$port" 2> /dev/null || { echo "main job: still answering after SIGTERM"; exit 1; }
