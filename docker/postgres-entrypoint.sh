#!/usr/bin/env bash
# compose.yaml's PostgreSQL: on the first start a cluster in /var/lib/fluoro-db with the user
# and database "fluoro" (password: the secret's first line), then the server, listening on the
# compose network with scram-sha-256 for every host.
set -euo pipefail
data=/var/lib/fluoro-db/15
bin=/usr/lib/postgresql/15/bin
if [ ! -s "$data/PG_VERSION" ]; then
  pw=/run/secrets/fluoro_db_password
  [ -s "$pw" ] || { echo "postgres: no password in $pw (compose.yaml's secret)" >&2; exit 1; }
  head -n1 "$pw" > /tmp/pw
  "$bin/initdb" -D "$data" -U fluoro --pwfile=/tmp/pw --auth-local=trust --auth-host=scram-sha-256 -E UTF8
  rm -f /tmp/pw
  echo "host all all 0.0.0.0/0 scram-sha-256" >> "$data/pg_hba.conf"
  "$bin/pg_ctl" -D "$data" -o "-c listen_addresses='' -c unix_socket_directories=/tmp" -w start
  "$bin/createdb" -h /tmp -U fluoro fluoro
  "$bin/pg_ctl" -D "$data" -w stop
fi
exec "$bin/postgres" -D "$data" -c listen_addresses='*' -c unix_socket_directories=/tmp
