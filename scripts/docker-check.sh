#!/usr/bin/env bash
# The container check (not in CI: it needs Docker and about 15 minutes on 2 cores). Starts
# dockerd if it is not running, makes the debian:12-slim base image with debootstrap when there
# is none (no registry here), builds the CPU, HAProxy, PostgreSQL and Orthanc images, starts
# compose.yaml (two nodes and HAProxy, published on 127.0.0.1:8080, a token and a database
# password made for the run), then checks: health, a session created and streamed through
# HAProxy with the token, a request without the token refused, a node killed and a new session
# on the other, the lost session's record read from PostgreSQL, and an ended session's dose
# report in Orthanc. Prints the image size.
#   bash scripts/docker-check.sh
set -euo pipefail
cd "$(dirname "$0")/.."
need=()
command -v dockerd > /dev/null || need+=(docker.io)   # the daemon: a docker CLI alone is not enough
command -v docker-compose > /dev/null || need+=(docker-compose)
command -v debootstrap > /dev/null || need+=(debootstrap)
command -v curl > /dev/null || need+=(curl)
if [ ${#need[@]} -gt 0 ]; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}"
fi
if ! docker info > /dev/null 2>&1; then
  (dockerd --iptables=false --storage-driver=vfs > /tmp/fluoro-dockerd.log 2>&1 &)
  for _ in $(seq 60); do docker info > /dev/null 2>&1 && break; sleep 1; done
fi
if ! docker image inspect debian:12-slim > /dev/null 2>&1; then
  root=$(mktemp -d)
  chmod 755 "$root"   # mktemp's 0700 would become the image's /, closed to the non-root user
  debootstrap --variant=minbase bookworm "$root" > /tmp/fluoro-debootstrap.log
  tar -C "$root" -c . | docker import - debian:12-slim
  rm -rf "$root"
fi
t0=$(date +%s)
docker build --network host -q -f docker/Dockerfile.cpu -t fluorod:cpu . > /dev/null
docker build --network host -q -f docker/Dockerfile.haproxy -t fluoro-haproxy . > /dev/null
docker build --network host -q -f docker/Dockerfile.postgres -t fluoro-postgres . > /dev/null
docker build --network host -q -f docker/Dockerfile.orthanc -t fluoro-orthanc . > /dev/null
echo "docker-check: images built in $(( $(date +%s) - t0 )) s; fluorod:cpu is $(docker image inspect fluorod:cpu --format '{{.Size}}' | awk '{printf "%.0f MB", $1/1e6}')"
work=$(mktemp -d)
umask 077
head -c 24 /dev/urandom | base64 | tr -d '/+=' > "$work/tokens.txt"
chmod 644 "$work/tokens.txt"   # read by the non-root user in the container
token=$(cat "$work/tokens.txt")
export FLUORO_TOKEN_FILE="$work/tokens.txt"
pw=$(head -c 18 /dev/urandom | base64 | tr -d '/+=')
echo "$pw" > "$work/db-password.txt"
echo "{\"database\": \"postgresql://fluoro:$pw@postgres:5432/fluoro\"}" > "$work/database.json"
chmod 644 "$work/db-password.txt" "$work/database.json"
export FLUORO_DB_PASSWORD_FILE="$work/db-password.txt" FLUORO_DATABASE_FILE="$work/database.json"
compose=(docker-compose -p fluorocheck -f docker/compose.yaml)
trap '"${compose[@]}" down -t 2 > /dev/null 2>&1 || true; rm -rf "$work"' EXIT
"${compose[@]}" up -d --no-build
ok=0
for _ in $(seq 90); do curl -sf http://127.0.0.1:8080/healthz > /dev/null && { ok=1; break; }; sleep 1; done
[ $ok = 1 ] || { "${compose[@]}" logs --tail 30; echo "docker-check: not healthy"; exit 1; }
echo "docker-check: healthy through HAProxy on 127.0.0.1:8080"
code=$(curl -s -o /dev/null -w '%{http_code}' -XPOST http://127.0.0.1:8080/v1/sessions -d '{}')
[ "$code" = 401 ] || { echo "docker-check: a session without a token got $code, not 401"; exit 1; }
echo "docker-check: no token -> 401"
session=$(curl -sf -H "Authorization: Bearer $token" -XPOST http://127.0.0.1:8080/v1/sessions -d '{"fps":5,"detector":{"cols":64,"rows":64}}')
id=$(echo "$session" | sed -n 's/.*"id":"\([^"]*\)".*/\1/p')
echo "docker-check: session $id created through HAProxy"
parts=$(timeout 3 curl -s "http://127.0.0.1:8080/v1/sessions/$id/mjpeg?token=$token" | grep -ac 'Content-Type: image/jpeg' || true)
[ "$parts" -gt 3 ] || { echo "docker-check: only $parts MJPEG parts in 3 s"; exit 1; }
echo "docker-check: $parts MJPEG frames in 3 s"
node=fluorod${id:1:1}
docker kill "fluorocheck_${node}_1" > /dev/null
sleep 2
other=$(curl -sf -H "Authorization: Bearer $token" -XPOST http://127.0.0.1:8080/v1/sessions -d '{"fps":5}' | sed -n 's/.*"id":"\([^"]*\)".*/\1/p')
[ -n "$other" ] && [ "${other:0:2}" != "${id:0:2}" ] || { echo "docker-check: no session on the surviving node ($other)"; exit 1; }
echo "docker-check: $node killed; new session $other on the other node; health $(curl -s http://127.0.0.1:8080/healthz | head -c 60)..."
# The killed node's session: its record's last checkpoint, from PostgreSQL through the other.
live=$(curl -sf -H "Authorization: Bearer $token" "http://127.0.0.1:8080/v1/records/$id" | grep -o '"live":[a-z]*' || true)
[ "$live" = '"live":true' ] || { echo "docker-check: the lost session's record is not in the database ($live)"; exit 1; }
echo "docker-check: the lost session's record read from PostgreSQL through the surviving node"
curl -sf -H "Authorization: Bearer $token" -XDELETE "http://127.0.0.1:8080/v1/sessions/$other" > /dev/null
# Its dose report goes to Orthanc by STOW-RS (the only node left answers /metrics).
sent=0
for _ in $(seq 30); do
  sent=$(curl -sf -H "Authorization: Bearer $token" http://127.0.0.1:8080/metrics | sed -n 's/^fluoro_pacs_sent_total \([0-9]*\).*/\1/p')
  [ "${sent:-0}" -gt 0 ] && break
  sleep 1
done
[ "${sent:-0}" -gt 0 ] || { echo "docker-check: the ended session's dose report did not reach Orthanc"; exit 1; }
echo "docker-check: the ended session's dose report is in Orthanc"
echo "docker-check: passed"
