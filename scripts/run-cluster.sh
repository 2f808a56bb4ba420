#!/usr/bin/env bash
# Several fluorod nodes behind HAProxy on loopback: node i listens on PORT+i with --node-id ni,
# HAProxy on PORT (config from docker/haproxy-config.sh, the same generator the compose file's
# config comes from). HAProxy sends each node a PROXY v2 header (--send-proxy) and the nodes
# trust it (--trusted-proxy 127.0.0.1), so that their caps and logs see the clients. Runs until
# Ctrl-C, then stops everything.
#   bash scripts/run-cluster.sh [--nodes 2] [--port 8080] [-- extra fluorod flags]
set -euo pipefail
cd "$(dirname "$0")/.."
nodes=2
port=8080
while [ $# -gt 0 ]; do
  case "$1" in
    --nodes) nodes=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    --) shift; break ;;
    *) echo "run-cluster: unknown option $1" >&2; exit 2 ;;
  esac
done
bash scripts/install-deps.sh --cluster
bash scripts/build.sh
run=$(mktemp -d)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$run"
}
trap cleanup EXIT INT TERM
servers=()
for i in $(seq 1 "$nodes"); do
  ./build/server/fluorod --port $((port + i)) --node-id "n$i" --web-root client-demo/web \
    --trusted-proxy 127.0.0.1 "$@" \
    2> >(sed "s/^/[n$i] /" >&2) &
  pids+=($!)
  servers+=("n$i=127.0.0.1:$((port + i))")
done
bash docker/haproxy-config.sh --send-proxy "127.0.0.1:$port" "${servers[@]}" > "$run/haproxy.cfg"
haproxy -db -f "$run/haproxy.cfg" &
pids+=($!)
echo "run-cluster: $nodes fluorod node(s) behind HAProxy on http://127.0.0.1:$port"
wait -n "${pids[@]}"
