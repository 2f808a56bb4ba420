#!/usr/bin/env python3
"""One fluorod node against two behind HAProxy, and sessions joining a loaded node, measured
with fluoro-loadtest on this machine (docs/BENCHMARKS.md, "fluorod under load").

    python3 bench/node_load.py --daemon before=/path/to/old/fluorod --daemon after=build/server/fluorod

Each daemon (label=path) runs every case in turn, in the same run, so that the rows compare:
  node:    one node on loopback, N sessions x size x 30 fps, every session sweeping its C-arm;
  cluster: two nodes of the same daemon behind HAProxy (leastconn), the same load;
  join:    A sessions stream, B more join 4 s later; the first A's frame intervals over the join.
Prints one markdown table per case and writes everything to --json. Takes a few minutes;
not part of CI (timings are never asserted).
"""
import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url, timeout=20):
    end = time.time() + timeout
    while time.time() < end:
        try:
            urllib.request.urlopen(url + "/healthz", timeout=1).read()
            return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError("no answer from " + url)


def start_node(daemon, port, node_id=None):
    args = [daemon, "--port", str(port), "--io-threads", "2", "--encode-threads", "2",
            "--log-level", "error", "--max-sessions", "64"]
    if node_id:
        args += ["--node-id", node_id]
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_http("http://127.0.0.1:%d" % port)
    return p


def metric(url, name):
    text = urllib.request.urlopen(url + "/metrics", timeout=5).read().decode()
    m = re.search(r"(?m)^%s (\S+)" % re.escape(name), text)
    return float(m.group(1)) if m else float("nan")


def loadtest(loadtest_bin, url, sessions, size, duration, warmup, out, control_hz=60):
    subprocess.run([loadtest_bin, "--url", url, "--sessions", str(sessions), "--fps", "30",
                    "--duration", str(duration), "--size", size, "--warmup", str(warmup),
                    "--control-hz", str(control_hz), "--json", out], check=True,
                   stdout=subprocess.DEVNULL)
    return json.load(open(out))


def summary_row(d):
    s = d["summary"]
    return {"fps_median": s["fps_median"], "fps_total": s["fps_total"],
            "interval_p50": s["interval_ms_p50"], "interval_p99": s["interval_ms_p99"],
            "latency_p50": s["latency_ms_p50"], "latency_p99": s["latency_ms_p99"],
            "dropped": s["dropped"], "errors": s["errors"]}


def node_case(a, daemon, sessions, size, tmp):
    port = free_port()
    url = "http://127.0.0.1:%d" % port
    p = start_node(daemon, port)
    try:
        d = loadtest(a.loadtest, url, sessions, size, a.duration, 1, tmp + "/node.json")
        row = summary_row(d)
        rendered = metric(url, "fluoro_frames_rendered_total")
        reduced = metric(url, "fluoro_frames_reduced_total")  # nan on a daemon without it
        row["reduced_share"] = reduced / rendered if rendered > 0 else float("nan")
        return row
    finally:
        p.terminate()
        p.wait()


def cluster_case(a, daemon, sessions, size, tmp):
    base = free_port()
    ports = [free_port() for _ in range(2)]
    nodes = [start_node(daemon, port, "n%d" % (i + 1)) for i, port in enumerate(ports)]
    cfg = subprocess.run(["bash", str(ROOT / "docker/haproxy-config.sh"), "127.0.0.1:%d" % base] +
                         ["n%d=127.0.0.1:%d" % (i + 1, port) for i, port in enumerate(ports)],
                         check=True, capture_output=True, text=True).stdout
    cfg_path = tmp + "/haproxy.cfg"
    Path(cfg_path).write_text(cfg)
    proxy = subprocess.Popen(["haproxy", "-db", "-f", cfg_path], stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
    try:
        url = "http://127.0.0.1:%d" % base
        wait_http(url)
        return summary_row(loadtest(a.loadtest, url, sessions, size, a.duration, 1,
                                    tmp + "/cluster.json"))
    finally:
        for p in [proxy] + nodes:
            p.terminate()
            p.wait()


def join_case(a, daemon, first, joiners, size, control_hz, tmp):
    port = free_port()
    url = "http://127.0.0.1:%d" % port
    p = start_node(daemon, port)
    try:
        out = tmp + "/first.json"
        lt = subprocess.Popen([a.loadtest, "--url", url, "--sessions", str(first), "--fps", "30",
                               "--duration", "10", "--size", size, "--warmup", "2",
                               "--json", out], stdout=subprocess.DEVNULL)
        time.sleep(4)  # the first ones stream; then the joiners arrive
        loadtest(a.loadtest, url, joiners, size, 6, 0, tmp + "/joiners.json", control_hz)
        lt.wait()
        return summary_row(json.load(open(out)))
    finally:
        p.terminate()
        p.wait()


def cell(v, fmt="%.1f"):
    return "-" if v != v else fmt % v  # nan: the daemon has no such counter


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--daemon", action="append", required=True, help="LABEL=PATH")
    ap.add_argument("--loadtest", default=str(ROOT / "build/client-demo/fluoro-loadtest"))
    ap.add_argument("--duration", type=float, default=8)
    ap.add_argument("--node", default="1x256,4x256,8x256,16x256,1x512,4x512,16x512",
                    help="SESSIONSxSIZE,... for one node")
    ap.add_argument("--cluster", default="4x256,8x256", help="SESSIONSxSIZE,... for two nodes")
    ap.add_argument("--join", default="4+12x512,4+12x256,4+12x512@1",
                    help="FIRST+JOINERSxSIZE[@HZ],...: HZ the joiners' control rate (60)")
    ap.add_argument("--json", default="")
    a = ap.parse_args()
    daemons = [d.split("=", 1) for d in a.daemon]
    results = {"machine": os.uname().nodename, "cores": os.cpu_count(), "node": [],
               "cluster": [], "join": []}

    def cases(spec):
        for c in filter(None, spec.split(",")):
            n, s = c.split("x")
            yield n, "%sx%s" % (s, s)

    with tempfile.TemporaryDirectory() as tmp:
        for n, size in cases(a.node):
            for label, path in daemons:
                r = node_case(a, path, int(n), size, tmp)
                results["node"].append({"daemon": label, "sessions": int(n), "size": size, **r})
                print("node", label, n, size, r, file=sys.stderr)
        for n, size in cases(a.cluster):
            for label, path in daemons:
                r = cluster_case(a, path, int(n), size, tmp)
                results["cluster"].append({"daemon": label, "sessions": int(n), "size": size,
                                           **r})
                print("cluster", label, n, size, r, file=sys.stderr)
        for c in filter(None, a.join.split(",")):
            n, rest = c.split("x")
            px, _, hz = rest.partition("@")
            first, joiners = map(int, n.split("+"))
            size, hz = "%sx%s" % (px, px), float(hz or 60)
            for label, path in daemons:
                r = join_case(a, path, first, joiners, size, hz, tmp)
                results["join"].append({"daemon": label, "first": first, "joiners": joiners,
                                        "size": size, "control_hz": hz, **r})
                print("join", label, n, size, r, file=sys.stderr)

    print("| nodes | daemon | sessions | size | fps per session (median) | frames/s in all | "
          "interval ms p50 / p99 | pose-to-frame ms p50 / p99 | frames at a cheaper level | "
          "dropped | errors |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for nodes, key in ((1, "node"), (2, "cluster")):
        for r in results[key]:
            share = r.get("reduced_share", float("nan"))
            print("| %d | %s | %d | %s | %.1f | %.1f | %.1f / %.1f | %.1f / %.1f | %s | %d | %d |" % (
                nodes, r["daemon"], r["sessions"], r["size"].replace("x", "×"), r["fps_median"],
                r["fps_total"], r["interval_p50"], r["interval_p99"], r["latency_p50"],
                r["latency_p99"], cell(100 * share, "%.0f %%"), r["dropped"], r["errors"]))
    print()
    print("| daemon | streaming | joining at +4 s | joiners' controls/s | size | their fps "
          "(median) | their interval ms p50 / p99 | p99 in periods |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in results["join"]:
        print("| %s | %d | %d | %g | %s | %.1f | %.1f / %.1f | %.1f |" % (
            r["daemon"], r["first"], r["joiners"], r["control_hz"], r["size"].replace("x", "×"),
            r["fps_median"],
            r["interval_p50"], r["interval_p99"], r["interval_p99"] / (1000 / 30)))
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
