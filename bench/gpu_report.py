"""One JSON from a bench/gpu.sh measurement folder: the renderer sweeps' rows, each load test's
summary with the GPU's utilisation and memory over its phase (nvidia-smi, one sample a second),
and the card. Standard library only: it runs in whatever python3 the GPU machine has.

    python3 bench/gpu_report.py run|rehearse OUT_DIR > OUT_DIR/gpu.json
"""

from __future__ import annotations

import json
import pathlib
import sys


def main() -> None:
    mode, out = sys.argv[1], pathlib.Path(sys.argv[2])
    phases: dict[str, float] = {}
    for line in (out / "phases.txt").read_text().splitlines():
        name, t = line.split()
        phases[name] = float(t)
    samples: list[tuple[float, float, float]] = []  # time, utilisation %, memory used MiB
    smi = out / "smi.csv"
    if smi.exists():
        for line in smi.read_text().splitlines():
            parts = [p.strip() for p in line.split(",")]
            try:
                samples.append((float(parts[0]), float(parts[1]), float(parts[2])))
            except (IndexError, ValueError):
                continue  # a sample nvidia-smi could not take

    def gpu_over(start: float, end: float) -> dict[str, float | None]:
        inside = [s for s in samples if start <= s[0] <= end]
        if not inside:
            return {"gpu_util_pct_mean": None, "gpu_util_pct_max": None, "gpu_mem_mib_max": None}
        return {"gpu_util_pct_mean": sum(s[1] for s in inside) / len(inside),
                "gpu_util_pct_max": max(s[1] for s in inside),
                "gpu_mem_mib_max": max(s[2] for s in inside)}

    renderer = []
    for f in sorted(out.glob("sweep-*.json")):
        k = f.stem.split("-")[1]
        span = gpu_over(phases[f"sweep-{k}-start"], phases[f"sweep-{k}-end"])
        for row in json.loads(f.read_text()):
            renderer.append({**row, **span})
    loadtest = []
    for f in sorted(out.glob("load-*.json"), key=lambda p: int(p.stem.split("-")[1])):
        n = f.stem.split("-")[1]
        r = json.loads(f.read_text())
        loadtest.append({"sessions": r["sessions"], "fps_requested": r["fps_requested"],
                         "size": r["size"], "format": r["format"], "duration_s": r["duration_s"],
                         "summary": r["summary"],
                         **gpu_over(phases[f"load-{n}-start"], phases[f"load-{n}-end"])})
    gpu = None
    name = out / "gpu-name.txt"
    if name.exists() and name.read_text().strip():
        line = name.read_text().splitlines()[0]
        parts = [p.strip() for p in line.split(",")]
        # "NVIDIA H100 80GB HBM3, 580.95.05, 81559 MiB"; anything else (an NVML error) as read.
        gpu = ({"name": parts[0], "driver": parts[1], "memory_total": parts[2]}
               if len(parts) == 3 else {"nvidia_smi": line})
    print(json.dumps({"mode": mode, "gpu": gpu, "renderer": renderer, "loadtest": loadtest,
                      "nvidia_smi_samples": len(samples)}, indent=2))


if __name__ == "__main__":
    main()
