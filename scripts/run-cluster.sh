#!/usr/bin/env bash
# Several fluorod nodes behind HAProxy on loopback: node i listens on PORT+i with --node-id ni,
# HAProxy on PORT (config from docker/haproxy-config.sh, the same generator the compose file's
# config comes from). HAProxy sends each node a PROXY v2 header (--send-proxy) and the nodes
# trust it (--trusted-proxy 127.0.0.1), so that their caps and logs see the clients. With
# --postgres, Debian's PostgreSQL starts beside them (a throw-away cluster on PORT+100) and the
# nodes keep their records there (--database, each its runs under a --state-dir of its own):
# a client whose node is stopped continues its record on another. Runs until Ctrl-C, then
# stops everything.
#   bash scripts/run-cluster.sh [--nodes 2] [--port 8080] [--postgres] [-- extra fluorod flags]
set -euo pipefail
cd "$(dirname "$0")/.."
nodes=2
port=8080
postgres=0
while [ $# -gt 0 ]; do
  case "$1" in
    --nodes) nodes=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    --postgres) postgres=1; shift ;;
    --) shift; break ;;
    *) echo "run-cluster: unknown option $1" >&2; exit 2 ;;
  esac
done
bash scripts/install-deps.sh --cluster
bash scripts/build.sh
run=$(mktemp -d)
pids=()
pg=/usr/lib/postgresql/15/bin
as=()
[ "$(id -u)" = 0 ] && as=(runuser -u postgres --)   # initdb and postgres refuse root
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  [ "$postgres" = 1 ] && "${as[@]}" "$pg/pg_ctl" -D "$run/pg" -m fast stop > /dev/null 2>&1 || true
  wait 2>/dev/null || true
  rm -rf "$run"
}
trap cleanup EXIT INT TERM
database=()
if [ "$postgres" = 1 ]; then
  chmod 755 "$run"
  password=$(head -c 18 /dev/urandom | base64 | tr -d '/+=')
  (umask 077; echo "$password" > "$run/pw")
  [ "$(id -u)" = 0 ] && chown postgres "$run/pw"
  install -d -m 700 "$run/pg" && { [ "$(id -u)" = 0 ] && chown postgres "$run/pg" || true; }
  "${as[@]}" "$pg/initdb" -D "$run/pg" -U fluoro --pwfile="$run/pw" --auth-local=trust \
    --auth-host=scram-sha-256 -E UTF8 > "$run/initdb.log"
  "${as[@]}" "$pg/pg_ctl" -D "$run/pg" -l "$run/pg/server.log" -w \
    -o "-p $((port + 100)) -k $run/pg -c listen_addresses=127.0.0.1" start > /dev/null
  # The URL in a config file, so that the password is in no process list.
  (umask 077; echo "{\"database\": \"postgresql://fluoro:$password@127.0.0.1:$((port + 100))/postgres\"}" > "$run/database.json")
  database=(--config "$run/database.json")
  echo "run-cluster: PostgreSQL on 127.0.0.1:$((port + 100)) keeps the records"
fi
servers=()
for i in $(seq 1 "$nodes"); do
  state=()
  [ "$postgres" = 1 ] && state=(--state-dir "$run/state-n$i")
  ./build/server/fluorod --port $((port + i)) --node-id "n$i" --web-root client-demo/web \
    --trusted-proxy 127.0.0.1 "${database[@]}" "${state[@]}" "$@" \
    2> >(sed "s/^/[n$i] /" >&2) &
  pids+=($!)
  servers+=("n$i=127.0.0.1:$((port + i))")
done
bash docker/haproxy-config.sh --send-proxy "127.0.0.1:$port" "${servers[@]}" > "$run/haproxy.cfg"
haproxy -db -f "$run/haproxy.cfg" &
pids+=($!)
echo "run-cluster: $nodes fluorod node(s) behind HAProxy on http://127.0.0.1:$port"
wait -n "${pids[@]}"
