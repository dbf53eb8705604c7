#!/usr/bin/env python3
"""numpy (its BLAS) f32 matmul at the shapes of `sccloc bench kernels`, for docs/benchmarks.md.

Usage: python3 weights-tools/bench_numpy.py [--iters N] [--json]
Reports the median wall time per call, GFLOP/s (2*M*K*N / time) and the process CPU time per
call (all BLAS threads), which shows how much CPU the call got on a shared machine.
"""
import argparse
import json
import os
import time

import numpy as np

# Same shapes as src/bin/sccloc/bench.rs MATMUL_SHAPES: out[M, N] = a[M, K] @ w[N, K].T
SHAPES = [(257, 384, 1536), (577, 1024, 4096), (1601, 1024, 4096)]


def bench(m, k, n, iters, rng):
    a = rng.uniform(-1, 1, (m, k)).astype(np.float32)
    w = rng.uniform(-1, 1, (n, k)).astype(np.float32)
    out = np.empty((m, n), np.float32)
    np.matmul(a, w.T, out=out)  # warm-up
    times = []
    cpu0 = time.process_time()
    for _ in range(iters):
        t = time.perf_counter()
        np.matmul(a, w.T, out=out)
        times.append(time.perf_counter() - t)
    cpu = (time.process_time() - cpu0) / iters
    times.sort()
    med = times[len(times) // 2]
    return {
        "shape": f"{m}x{k}x{n}",
        "median_ms": med * 1e3,
        "min_ms": times[0] * 1e3,
        "gflops": 2.0 * m * k * n / med / 1e9,
        "cpu_ms": cpu * 1e3,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows = [bench(m, k, n, args.iters, rng) for (m, k, n) in SHAPES]
    info = {
        "numpy": np.__version__,
        "load_average": " ".join(f"{x:.2f}" for x in os.getloadavg()),
        "cpus": os.cpu_count(),
    }
    if args.json:
        print(json.dumps({"info": info, "rows": rows}, indent=2))
        return
    print(f"numpy {info['numpy']}, {info['cpus']} CPUs, load average {info['load_average']}")
    print(f"{'shape':>16} {'median ms':>10} {'min ms':>10} {'GFLOP/s':>9} {'cpu ms':>9}")
    for r in rows:
        print(f"{r['shape']:>16} {r['median_ms']:>10.1f} {r['min_ms']:>10.1f} {r['gflops']:>9.2f} {r['cpu_ms']:>9.0f}")


if __name__ == "__main__":
    main()
