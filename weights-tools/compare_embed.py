#!/usr/bin/env python3
"""Compares two safetensors files tensor by tensor (e.g. `sccloc embed` output against
embed_torch.py's): for every tensor name both hold, the max absolute difference, the max
difference relative to the largest magnitude of the reference, and the cosine similarity.
Exits 1 if a shape differs or a relative difference exceeds --rtol.

Example:
  python3 weights-tools/compare_embed.py q_torch.safetensors q_sccloc.safetensors --rtol 1e-3
"""

from __future__ import annotations

import argparse
import sys

import torch
from safetensors.torch import load_file


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("reference")
    ap.add_argument("candidate")
    ap.add_argument("--rtol", type=float, default=1e-3)
    ap.add_argument("--names", nargs="*", help="only these tensors (default: all common ones)")
    args = ap.parse_args()
    a, b = load_file(args.reference), load_file(args.candidate)
    names = args.names or sorted(set(a) & set(b))
    only = sorted(set(a) ^ set(b))
    if only and not args.names:
        print(f"only in one file (ignored): {only}")
    ok = True
    for n in names:
        if n not in a or n not in b:
            print(f"{n}: missing from {'reference' if n not in a else 'candidate'}")
            ok = False
            continue
        x, y = a[n].double(), b[n].double()
        if x.shape != y.shape:
            print(f"{n}: shape {list(x.shape)} vs {list(y.shape)}")
            ok = False
            continue
        diff = (x - y).abs().max().item()
        rel = diff / max(x.abs().max().item(), 1e-30)
        cos = torch.nn.functional.cosine_similarity(x.flatten(), y.flatten(), dim=0).item()
        bad = rel > args.rtol
        ok &= not bad
        print(f"{n:14s} {str(list(x.shape)):14s} max abs {diff:.3e}  rel {rel:.3e}  cos {cos:.8f}"
              f"{'  > rtol' if bad else ''}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
