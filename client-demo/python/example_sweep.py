#!/usr/bin/env python3
"""A C-arm sweep: the primary angle from -40 to 40 degrees in --frames steps, one contrast
injection halfway (the phantom's descending aorta, label 3), each step's frame written as a
16-bit PNG (the server's png16 payload, as it comes) and its pose-to-frame latency to a CSV.

    python3 example_sweep.py --url http://127.0.0.1:8080 --out sweep [--token T] [--frames 41]

Writes DIR/frame_000.png ... and DIR/latency.csv (index, frame, primary_deg, last_seq,
latency_ms, render_us, encode_us, payload_bytes, file).
"""

from __future__ import annotations

import argparse
import csv
import os
import pathlib
import statistics
import sys

from fluoro_client import Client, FluoroError, Session

AORTA = 3  # the phantom's descending aorta (GET /v1/volumes/phantom/vessels)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", required=True, help="http://host:port of fluorod")
    ap.add_argument("--out", required=True, type=pathlib.Path, help="folder for PNGs and CSV")
    ap.add_argument("--token", default=os.environ.get("FLUORO_TOKEN"),
                    help="bearer token (default $FLUORO_TOKEN)")
    ap.add_argument("--frames", type=int, default=41, help="steps of the sweep (default 41)")
    ap.add_argument("--size", type=int, default=256, help="detector pixels a side (default 256)")
    ap.add_argument("--fps", type=float, default=15, help="the session's frame rate")
    args = ap.parse_args()
    if args.frames < 1:
        ap.error("--frames must be at least 1")
    args.out.mkdir(parents=True, exist_ok=True)

    client = Client(args.url, token=args.token)
    spec = {"format": "png16", "fps": args.fps, "pose": {"primary_deg": -40},
            "detector": {"cols": args.size, "rows": args.size}}
    rows = []
    try:
        with Session(client, spec) as s:
            s.next_frame()  # streaming
            inject_seq = None
            for k in range(args.frames):
                angle = -40 + 80 * k / (args.frames - 1) if args.frames > 1 else 0.0
                if k == args.frames // 2:
                    inject_seq = s.inject(label=AORTA, rate_ml_s=4, duration_s=2)
                seq = s.pose(primary_deg=angle)
                frame = s.wait_frame(min_seq=seq)
                name = f"frame_{k:03d}.png"
                (args.out / name).write_bytes(frame.payload)
                h = frame.header
                rows.append([k, h.frame, f"{angle:.3f}", h.last_seq,
                             "" if frame.latency_ms is None else f"{frame.latency_ms:.3f}",
                             h.render_us, h.encode_us, h.payload_bytes, name])
            if inject_seq is not None:
                answer = s.wait_event(seq=inject_seq,
                                      where=lambda e: e["type"] in ("injection", "error"))
                if answer["type"] == "error":
                    print(f"injection refused: {answer['field']}: {answer['message']}",
                          file=sys.stderr)
                else:
                    print(f"injected into {answer.get('vessel_label')} at t = "
                          f"{answer['t_s']:.2f} s, peak {answer['peak_mg_ml']:.1f} mg/ml")
            session_id = s.id
        client.delete_session(session_id)
    except FluoroError as e:
        print(f"fluorod refused: {e}", file=sys.stderr)
        return 1

    with open(args.out / "latency.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["index", "frame", "primary_deg", "last_seq", "latency_ms", "render_us",
                    "encode_us", "payload_bytes", "file"])
        w.writerows(rows)
    latencies = sorted(float(r[4]) for r in rows if r[4])
    if latencies:
        p95 = latencies[min(len(latencies) - 1, int(0.95 * len(latencies)))]
        print(f"{len(rows)} frames in {args.out}: latency median "
              f"{statistics.median(latencies):.1f} ms, p95 {p95:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
