#!/usr/bin/env bash
# The conformance test: checks docs/openapi.yaml and docs/asyncapi.yaml, shows the check can
# fail (a renamed field in a recorded session answer, event and frame must fail), then holds
# every line of a wire log (FLUORO_WIRE_LOG, written by the C++ client during the end-to-end
# tests) to the specs. With URL, the running fluorod's GET /v1/openapi.json must equal the
# YAML ($FLUORO_TOKEN as its bearer token when set).
#   tests/conformance/run.sh LOGFILE [URL]
# Installs its validators from npm (package-lock.json) beside this script on first use.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
log=${1:?usage: run.sh LOGFILE [URL | FLUOROD]}
url=${2:-}
command -v node > /dev/null || { echo "conformance: node is not installed (scripts/install-deps.sh --test)"; exit 1; }
if [ ! -s "$log" ] || ! grep -q '[^[:space:]]' "$log"; then
  echo "conformance: the wire log '$log' is missing or empty: run the end-to-end tests (test_server) with FLUORO_WIRE_LOG=$log first"
  exit 1
fi
if [ ! -d "$here/node_modules/@asyncapi/parser" ] || [ ! -d "$here/node_modules/@apidevtools/swagger-parser" ]; then
  (cd "$here" && npm ci --no-audit --no-fund --loglevel=error)
fi
if [ -n "$url" ] && [ -x "$url" ] && [ -f "$url" ]; then
  run=$(mktemp -d)
  "$url" --port 0 --port-file "$run/port" --phantom-dims 32x32x30 2> "$run/fluorod.log" &
  pid=$!
  trap 'kill $pid 2> /dev/null; wait $pid 2> /dev/null; rm -rf "$run"' EXIT
  for _ in $(seq 100); do [ -s "$run/port" ] && break; sleep 0.1; done
  [ -s "$run/port" ] || { cat "$run/fluorod.log"; echo "conformance: fluorod did not start"; exit 1; }
  url="http://127.0.0.1:$(cat "$run/port")"
fi
node "$here/validate.mjs" --self-test ${url:+--url "$url"} "$log"
