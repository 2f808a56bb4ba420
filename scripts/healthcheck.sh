#!/usr/bin/env bash
# Exit 0 when the fluorod on 127.0.0.1:PORT (default 8080) answers GET /healthz with 200.
# Plain bash (/dev/tcp), so the container images need no curl: their HEALTHCHECK runs this.
set -euo pipefail
port=${1:-8080}
exec 3<>"/dev/tcp/127.0.0.1/$port"
printf 'GET /healthz HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n' >&3
IFS= read -r -t 5 status <&3
[[ "$status" == "HTTP/1."?" 200"* ]]
