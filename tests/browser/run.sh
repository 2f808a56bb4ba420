#!/usr/bin/env bash
# The browser test (ctest browser.page): installs playwright-core from npm (package-lock.json)
# beside this script, then runs page.test.mjs. The screenshot goes to $FLUORO_TEST_LOGS
# (default build/test-logs).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
fluorod=$1
web_root=$2
out=${FLUORO_TEST_LOGS:-$3}
command -v chromium > /dev/null || { echo "browser test: chromium is not installed (scripts/install-deps.sh --test)"; exit 1; }
if [ ! -d "$here/node_modules/playwright-core" ]; then
  (cd "$here" && npm ci --no-audit --no-fund --loglevel=error)
fi
# With HAProxy installed the page is also tested behind it, losing a node.
haproxy_config=""
command -v haproxy > /dev/null && haproxy_config="$here/../../docker/haproxy-config.sh"
exec node "$here/page.test.mjs" "$fluorod" "$web_root" "$out" $haproxy_config
