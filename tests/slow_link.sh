#!/usr/bin/env bash
# A stream through a slow link keeps at most one frame's worth unsent in the kernel: fluorod and
# fluoro-loadtest in a network namespace of their own, its loopback (MTU 1500) limited to
# 5 Mbit/s by tbf, one 20 fps 512² session with noise (about 57 kB a frame, 11 frames/s fit).
# Sampled with `ss` ten times a second, the server socket's unsent bytes (notsent) must stay
# under 96 KiB: TCP_NOTSENT_LOWAT is 16 KiB, and the write that finds less unsent may add up to
# one 64 KiB segment (measured: 78 kB at most). Before that bound, 0.9-1 MB (16 frames, 1.5 s
# of the link) waited there. Also: frames arrive, no errors.
# Needs root for unshare -n and tc: exits 77 (skipped) without them.
#   tests/slow_link.sh FLUOROD LOADTEST
set -euo pipefail
fluorod=$(realpath "$1")
loadtest=$(realpath "$2")
if [ "${FLUORO_INSIDE_NETNS:-}" != 1 ]; then
  if ! unshare -n true 2> /dev/null || ! command -v tc > /dev/null || ! command -v ss > /dev/null; then
    echo "slow_link: skipped: needs unshare -n (root), tc and ss"
    exit 77
  fi
  FLUORO_INSIDE_NETNS=1 exec unshare -n bash "$0" "$@"
fi
run=$(mktemp -d)
trap 'kill "$pid" 2> /dev/null || true; rm -rf "$run"' EXIT
ip link set lo up
ip link set lo mtu 1500   # lo's 64 KiB MTU is larger than any sane tbf burst
tc qdisc add dev lo root tbf rate 5mbit burst 32kb latency 50ms
"$fluorod" --port 0 --port-file "$run/port" --io-threads 2 --encode-threads 2 2> "$run/log" &
pid=$!
for _ in $(seq 300); do [ -s "$run/port" ] && break; sleep 0.1; done
[ -s "$run/port" ] || { cat "$run/log"; echo "slow_link: fluorod did not come up"; exit 1; }
port=$(cat "$run/port")
"$loadtest" --url "http://127.0.0.1:$port" --sessions 1 --fps 20 --control-hz 20 --duration 8 \
  --warmup 2 --size 512x512 --noise on --json "$run/report.json" > "$run/client.log" 2>&1 &
client=$!
sleep 3   # past the warm-up: the first frames and the link's slow start
for _ in $(seq 50); do
  ss -tinH state established "( sport = :$port )" >> "$run/ss.txt" || true
  echo "--" >> "$run/ss.txt"
  sleep 0.1
done
wait "$client" || { cat "$run/client.log"; echo "slow_link: the client failed"; exit 1; }
python3 - "$run/ss.txt" "$run/report.json" <<'PY'
import json, re, sys
samples = [int(n) for n in re.findall(r"notsent:(\d+)", open(sys.argv[1]).read())]
report = json.load(open(sys.argv[2]))["summary"]
worst = max(samples, default=0)
print(f"slow_link: unsent in the kernel at most {worst} bytes over {len(samples)} samples; "
      f"{report['fps_median']:.1f} fps at 5 Mbit/s, pose-to-frame p50 {report['latency_ms_p50']:.0f} ms, "
      f"p99 {report['latency_ms_p99']:.0f} ms, {report['bytes_per_s'] / max(report['fps_total'], 1e-9) / 1000:.1f} kB a frame")
ok = True
if report["frames"] < 20 or report["errors"]:
    print(f"slow_link: {report['frames']} frames, {report['errors']} errors: the stream did not flow")
    ok = False
if worst > 96 * 1024:
    print(f"slow_link: {worst} bytes waited unsent in the kernel (the bound is 96 KiB)")
    ok = False
sys.exit(0 if ok else 1)
PY
