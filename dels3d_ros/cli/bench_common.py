"""What every `dels3d bench` shares: machine and versions, a calibration workload timed in the same run,
median timing, memory, progress on stderr and per-case statistics."""

from __future__ import annotations

import os
import platform
import resource
import sys
import time
from importlib.metadata import version
from pathlib import Path

import numpy as np


def machine_info() -> dict:
    versions = {}
    for pkg in ("numpy", "scipy", "plyfile", "ros-rclpy"):
        try:
            versions[pkg] = version(pkg)
        except Exception:
            versions[pkg] = None
    return {"machine": platform.machine(), "processor": _cpu_model(), "cpus": os.cpu_count(),
            "python": platform.python_version(), "versions": versions, "calibration": calibration()}


def calibration(repeats: int = 7) -> dict:
    """Fixed workloads timed in the same run, so that figures of runs on machines of different speed (the same
    machine kind varies 2-3x) compare: a single-thread pure-Python loop and a numpy float32 matmul."""
    def python_loop():
        acc = 0
        for i in range(1_000_000):
            acc = (acc + i * i) % 1_000_003
        return acc

    a = np.random.default_rng(0).standard_normal((512, 512)).astype(np.float32)
    python_s, _ = median_time(python_loop, repeats)
    matmul_s, _ = median_time(lambda: [a @ a for _ in range(10)], repeats)
    return {"python_loop_ms": round(python_s * 1e3, 2), "numpy_matmul_ms": round(matmul_s * 1e3, 2),
            "workloads": "python: 1M iterations of acc = (acc + i*i) % 1000003; numpy: 10 x (512x512 float32 @ "
                         "512x512), numpy's default threads; median of 7 each"}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def median_time(fn, repeats: int) -> tuple[float, object]:
    """Median wall time (s) of repeats calls and the last result."""
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), out


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def case_stats(case: str, times_s: list[float]) -> dict:
    ms = np.array(times_s) * 1e3
    return {"case": case, "median_ms": round(float(np.median(ms)), 3),
            "p95_ms": round(float(np.percentile(ms, 95)), 3), "frames": len(ms)}


def print_result(result: dict, json_only: bool) -> None:
    """A benchmark's figures one per line (unless json_only), then the JSON object on the last line."""
    import json

    if not json_only:
        width = max(len(k) for k in result)
        for k, v in result.items():
            if k != "versions":
                print(f"{k:>{width}}: {v}")
    print(json.dumps(result))
