#!/usr/bin/env python3
"""A Gymnasium-style loop on fluorod, the way a reinforcement-learning agent would drive it.

The toy task: a guidewire advances along the phantom's descending aorta; the agent steers the
C-arm (primary and secondary angle steps) so that the wire's tip stays at the image centre.

    env = FluoroEnv(Client(url))
    obs, info = env.reset(seed=1)       # obs: float32 (rows, cols) line integrals
    obs, reward, terminated, truncated, info = env.step(np.array([d_primary, d_secondary, mm]))

Each step sends a pose and the wire's new points (a binary FLDP message) and waits for the
first frame that reflects both: observations are never stale. Here a random policy runs:

    python3 gym_loop.py --url http://127.0.0.1:8080 [--token T] [--steps 100] [--size 64]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from typing import Any

import numpy as np

from fluoro_client import Client, Session, project

AORTA = 3  # the phantom's descending aorta (GET /v1/volumes/phantom/vessels)


class FluoroEnv:
    """reset() -> (observation, info); step(action) -> (observation, reward, terminated,
    truncated, info). An action is [primary step (deg), secondary step (deg), advance (mm; the
    wire does not pull back)], each clipped to action_high."""

    action_high = np.array([5.0, 5.0, 10.0])

    def __init__(self, client: Client, size: int = 64, fps: float = 30,
                 max_steps: int = 50) -> None:
        axis = next(v for v in client.vessels("phantom") if v["label"] == AORTA)["centreline"]
        self._start, self._end = np.array(axis[0]), np.array(axis[1])
        self._length = float(np.linalg.norm(self._end - self._start))
        self._direction = (self._end - self._start) / self._length
        self.size = size
        self.max_steps = max_steps
        self._session = Session(client, {
            "format": "float32", "fps": fps, "detector": {"cols": size, "rows": size},
            "devices": [self._wire(10.0)]})
        self._rng = np.random.default_rng()
        self._pose = np.zeros(2)
        self._advanced = 10.0
        self._steps = 0

    def _points(self, advanced_mm: float) -> np.ndarray:
        """The wire: straight along the vessel's axis from its start, a point every 5 mm."""
        n = max(2, int(advanced_mm / 5) + 1)
        return self._start + np.outer(np.linspace(0, advanced_mm, n), self._direction)

    def _wire(self, advanced_mm: float) -> dict[str, Any]:
        return {"id": "wire", "kind": "guidewire", "diameter_mm": 0.89,
                "tip": {"length_mm": 30}, "points": self._points(advanced_mm)}

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._pose = self._rng.uniform(-20, 20, size=2)
        self._advanced = 10.0
        self._steps = 0
        self._session.devices([self._wire(self._advanced)])
        return self._observe(self._session.pose(primary_deg=self._pose[0],
                                                secondary_deg=self._pose[1]))

    def step(self, action: np.ndarray
             ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.clip(np.asarray(action, dtype=np.float64), -self.action_high, self.action_high)
        self._pose = np.clip(self._pose + a[:2], [-180, -90], [180, 90])
        self._advanced = float(np.clip(self._advanced + max(a[2], 0.0), 10, self._length))
        self._steps += 1
        self._session.pose(primary_deg=self._pose[0], secondary_deg=self._pose[1])
        seq = self._session.device_points("wire", self._points(self._advanced))
        obs, info = self._observe(seq)
        # The tip's distance from the image centre, in image widths: 0 is best.
        reward = -float(np.linalg.norm(info["tip_px"] - (self.size - 1) / 2)) / self.size
        terminated = self._advanced >= self._length
        return obs, reward, terminated, self._steps >= self.max_steps, info

    def _observe(self, seq: int) -> tuple[np.ndarray, dict[str, Any]]:
        frame = self._session.wait_frame(min_seq=seq)
        tip = self._points(self._advanced)[-1]
        return frame.image, {
            "frame": frame.header.frame, "last_seq": frame.header.last_seq,
            "latency_ms": frame.latency_ms, "render_us": frame.header.render_us,
            "tip_mm": tip, "tip_px": project(frame.header.projection, tip),
            "pose_deg": self._pose.copy()}

    def close(self) -> None:
        session_id = self._session.id
        self._session.close()
        self._session.client.delete_session(session_id)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", required=True, help="http://host:port of fluorod")
    ap.add_argument("--token", default=os.environ.get("FLUORO_TOKEN"),
                    help="bearer token (default $FLUORO_TOKEN)")
    ap.add_argument("--steps", type=int, default=100, help="environment steps (default 100)")
    ap.add_argument("--size", type=int, default=64, help="detector pixels a side (default 64)")
    ap.add_argument("--fps", type=float, default=30, help="the session's frame rate")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    env = FluoroEnv(Client(args.url, token=args.token), size=args.size, fps=args.fps)
    rng = np.random.default_rng(args.seed)
    rewards, latencies = [], []
    episodes = 1
    t0 = time.monotonic()
    try:
        obs, info = env.reset(seed=args.seed)
        for _ in range(args.steps):
            action = rng.uniform(-env.action_high, env.action_high)  # the agent goes here
            obs, reward, terminated, truncated, info = env.step(action)
            rewards.append(reward)
            if info["latency_ms"] is not None:
                latencies.append(info["latency_ms"])
            if terminated or truncated:
                episodes += 1
                obs, info = env.reset()
    finally:
        env.close()
    elapsed = time.monotonic() - t0
    print(f"{len(rewards)} steps, {episodes} episodes in {elapsed:.2f} s "
          f"({len(rewards) / elapsed:.1f} steps/s)")
    print(f"observation {obs.dtype} {obs.shape}, p from {obs.min():.3f} to {obs.max():.3f}")
    if rewards:
        print(f"reward mean {statistics.fmean(rewards):.4f}")
    if latencies:
        print(f"step latency median {statistics.median(latencies):.1f} ms, "
              f"max {max(latencies):.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
