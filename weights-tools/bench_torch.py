#!/usr/bin/env python3
"""PyTorch CPU forward time of DINOv2 ViT-S/14 and ViT-L/14 (official architecture, random
weights, built as dinov2/hub/backbones.py builds the published models), to put beside the
scc-loc GPU figures in docs/benchmarks.md.

Each model runs forward_features (all tokens, final norm) at each size, batch 1, under
torch.inference_mode, in f32: `--warmup` untimed runs, then the median of `--runs` timed runs.
The machine is usually shared, so the 1-minute load average is recorded before and after each
measurement.

Examples:
  python3 weights-tools/bench_torch.py                        # table
  python3 weights-tools/bench_torch.py --json                 # JSON on stdout
  python3 weights-tools/bench_torch.py --out weights-tools/bench_torch_results.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import torch  # noqa: E402

import dinov2_common as dc  # noqa: E402

DEFAULT_MODELS = ["vits14", "vitl14"]
DEFAULT_SIZES = [224, 336, 518]
DEFAULT_THREADS = 2  # the scc-loc dev machine has 2 cores


def forward_flops(name: str, h: int, w: int) -> int:
    """Multiply-adds x2 of one forward: patch embedding, per block qkv, attention (QK^T and AV),
    output projection and MLP; norms, softmax, GELU and the pos-embed interpolation omitted."""
    a = dc.ARCHS[name]
    d, depth = a["embed_dim"], a["depth"]
    n = (h // dc.PATCH_SIZE) * (w // dc.PATCH_SIZE)
    t = n + 1  # class token (these benchmarks use no registers)
    hidden = 4 * d
    patch = 2 * n * d * 3 * dc.PATCH_SIZE * dc.PATCH_SIZE
    per_block = 2 * t * d * 3 * d + 2 * 2 * t * t * d + 2 * t * d * d + 2 * 2 * t * d * hidden
    return patch + depth * per_block


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def bench(name: str, size: int, warmup: int, runs: int) -> dict:
    torch.manual_seed(0)
    model = dc.build_published(name)
    x = torch.randn(1, 3, size, size)
    load_before = os.getloadavg()[0]
    with torch.inference_mode():
        for _ in range(warmup):
            model.forward_features(x)
        times = []
        for _ in range(runs):
            t0 = time.perf_counter()
            out = model.forward_features(x)
            times.append(time.perf_counter() - t0)
    assert out["x_norm_patchtokens"].shape == (1, (size // 14) ** 2, dc.ARCHS[name]["embed_dim"])
    med = statistics.median(times)
    flops = forward_flops(name, size, size)
    return {
        "model": name,
        "size": size,
        "tokens": (size // 14) ** 2 + 1,
        "batch": 1,
        "median_ms": round(med * 1e3, 2),
        "min_ms": round(min(times) * 1e3, 2),
        "max_ms": round(max(times) * 1e3, 2),
        "runs": runs,
        "warmup": warmup,
        "gflop": round(flops / 1e9, 3),
        "effective_gflops": round(flops / med / 1e9, 2),
        "loadavg_1min_before": round(load_before, 2),
        "loadavg_1min_after": round(os.getloadavg()[0], 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", nargs="+", default=DEFAULT_MODELS, choices=sorted(dc.ARCHS))
    ap.add_argument("--sizes", nargs="+", type=int, default=DEFAULT_SIZES)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=DEFAULT_THREADS)
    ap.add_argument("--json", action="store_true", help="print JSON instead of the table")
    ap.add_argument("--out", help="also write the JSON to this file")
    args = ap.parse_args()
    for s in args.sizes:
        if s % dc.PATCH_SIZE:
            ap.error(f"--sizes {s}: not a multiple of {dc.PATCH_SIZE}")
    torch.set_num_threads(args.threads)

    rows = []
    for name in args.models:
        for size in args.sizes:
            rows.append(bench(name, size, args.warmup, args.runs))
            if not args.json:
                r = rows[-1]
                print(f"{r['model']:7s} {r['size']:4d}²  {r['median_ms']:10.1f} ms  "
                      f"(min {r['min_ms']:.1f}, max {r['max_ms']:.1f})  {r['gflop']:8.1f} GFLOP  "
                      f"{r['effective_gflops']:6.1f} GFLOP/s  load {r['loadavg_1min_before']:.2f}"
                      f"->{r['loadavg_1min_after']:.2f}", flush=True)
    result = {
        "date_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "machine": {
            "cpu": cpu_model(),
            "logical_cpus": os.cpu_count(),
            "platform": platform.platform(),
            "note": "shared machine: see the load averages per row",
        },
        "torch_version": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "dtype": "f32",
        "what": "official DinoVisionTransformer forward_features, random weights, no registers, "
                "pos_embed built for 518 (interpolated at 224/336), inference_mode",
        **dc.dinov2_provenance(),
        "results": rows,
    }
    text = json.dumps(result, indent=2)
    if args.json:
        print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
