#!/usr/bin/env bash
# Prints an HAProxy config for fluorod nodes: haproxy-config.sh BIND_ADDR:PORT ID=HOST:PORT ...
# - A new session (POST /v1/sessions, and everything else without a session id) goes to the
#   node with the fewest connections (leastconn). Every session keeps a WebSocket or MJPEG
#   stream open, so that is the node streaming to the fewest clients.
# - A request naming a session (/v1/sessions/ID-sN...) goes to node ID: fluorod --node-id ID
#   prefixes its session ids. If that node is down, the request goes elsewhere and gets a 404,
#   and the client recreates its session (SessionClient::Options::recreate).
# - Health checks on GET /healthz every 500 ms; a node is out after 2 failures.
# - --send-proxy: each connection to a node starts with a PROXY v2 header naming the client
#   (send-proxy-v2; the health checks' say LOCAL), for nodes started with --trusted-proxy ADDR
#   (this proxy's address as they see it): their per-address caps and logs then see the clients,
#   and the checks count against no cap.
# Used by scripts/run-cluster.sh (loopback) and docker/compose.yaml (containers) alike.
set -euo pipefail
send_proxy=""
if [ "${1:-}" = "--send-proxy" ]; then
  send_proxy=" send-proxy-v2"
  shift
fi
if [ $# -lt 2 ]; then
  echo "usage: $0 [--send-proxy] BIND_ADDR:PORT ID=HOST:PORT [ID=HOST:PORT ...]" >&2
  exit 2
fi
bind=$1
shift
cat <<CFG
global
    maxconn 4096

defaults
    mode http
    timeout connect 2s
    timeout client 60s
    timeout server 60s
    timeout tunnel 1h        # WebSocket and MJPEG streams
    option redispatch        # a connection refused by a dead node is retried on another
    retries 2
    retry-on conn-failure empty-response
    default-server init-addr last,libc,none   # start even before the nodes' names resolve

frontend fluoro
    bind ${bind}
    default_backend fluorod

backend fluorod
    balance leastconn
    option httpchk GET /healthz
    http-check expect status 200
CFG
for node in "$@"; do
  id=${node%%=*}
  addr=${node#*=}
  echo "    use-server ${id} if { path_beg /v1/sessions/${id}- }"
done
for node in "$@"; do
  id=${node%%=*}
  addr=${node#*=}
  echo "    server ${id} ${addr} check inter 500ms fall 2 rise 1${send_proxy}"
done
